#!/usr/bin/env python3
"""Whole syntheses (every solve) of hycbf beside hj_reachability running the same solves
(bench/README.md, "Whole syntheses").

    python3 bench/synth_compare.py                       # ACC and Dubins
    python3 bench/synth_compare.py --cases acc --runs 3
    python3 bench/synth_compare.py --hj-runs 0           # hycbf's scenarios only

hycbf runs as a subprocess of `examples/synth_bench.rs` (release build), as a job runs a synthesis,
through the store's solve cache and checkpoints on a temporary SQLite file, in three scenarios per
run: cold (a fresh store), after a one-guard edit (on the cold run's store), and resumed (a fresh
store; the job stopped after 60% of the cold run's time without a last checkpoint, losing what a SIGKILL loses, then
run again; its grids are compared with the cold run's). hj_reachability runs the very same solves:
`synth_bench --solves DIR` writes each solve's starting values and target, and a worker of this
script solves each with its mode's dynamics and the control box after hycbf's reserve (20% of each
range kept back about its centre), the target as the value postprocessor, to the horizon (hj has no
convergence stop), JAX's compile excluded (a one-step solve first, untimed). The solves are timed
one after the other; hycbf runs a synthesis's independent solves in parallel on the same cores.
Results: bench/out/synth/results.json and results.md.
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import hj_compare as hc

BENCH = Path(__file__).resolve().parent
ROOT = BENCH.parent
OUT = BENCH / "out" / "synth"
EXAMPLE = ROOT / "target" / "release" / "examples" / "synth_bench"

# name, spec, the edit (transition index and its moved guard)
CASES = [
    ("acc", ROOT / "api" / "examples" / "acc.json", "0:p - 103"),
    ("dubins", ROOT / "api" / "examples" / "dubins.json", "0:x - x_wet - 0.6"),
]


def run_hycbf(spec, edit, runs, checkpoint_secs):
    cmd = [str(EXAMPLE), str(spec), "--runs", str(runs), "--edit", edit, "--checkpoint-secs", str(checkpoint_secs)]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"hycbf failed ({' '.join(cmd)}): {res.stderr.strip()}")
    return [json.loads(x) for x in res.stdout.splitlines() if x.startswith("{")]


def write_solves(spec, out):
    res = subprocess.run([str(EXAMPLE), str(spec), "--solves", str(out)], capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"hycbf --solves failed: {res.stderr.strip()}")
    return json.loads((out / "solves.json").read_text())


def worker(args):
    """Solves one of the written solves with hj_reachability: compile on a one-step solve, then
    time the whole horizon once."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    import hj_reachability as hj

    spec = json.loads(Path(args.spec).read_text())
    mode = next(m for m in spec["modes"] if m["name"] == args.mode)
    n = len(spec["states"])
    ev = hc.make_eval(spec, jnp)
    f_code = [hc.compile_expr(e) for e in mode["f"]]
    g_code = [[hc.compile_expr(e) for e in row] for row in mode["g"]]
    scalar = lambda e: float(eval(hc.compile_expr(e), {"__builtins__": {}},  # noqa: S307
                                  {**hc.expr_namespace(jnp), **spec.get("params", {})}))
    lo = [scalar(e) for e in mode["u_min"]]
    hi = [scalar(e) for e in mode["u_max"]]
    keep = 1.0 - args.reserve
    u_lo = jnp.array([0.5 * (a + b) - keep * 0.5 * (b - a) for a, b in zip(lo, hi)], dtype=jnp.float32)
    u_hi = jnp.array([0.5 * (a + b) + keep * 0.5 * (b - a) for a, b in zip(lo, hi)], dtype=jnp.float32)

    class SpecDynamics(hj.ControlAndDisturbanceAffineDynamics):
        def __init__(self):
            super().__init__("max", "min", hj.sets.Box(u_lo, u_hi),
                             hj.sets.Box(jnp.zeros(1, jnp.float32), jnp.zeros(1, jnp.float32)))

        def open_loop_dynamics(self, state, time):
            return jnp.stack([jnp.asarray(ev(c, state), jnp.float32) for c in f_code])

        def control_jacobian(self, state, time):
            return jnp.stack([jnp.stack([jnp.asarray(ev(c, state), jnp.float32) for c in row]) for row in g_code])

        def disturbance_jacobian(self, state, time):
            return jnp.zeros((n, 1), jnp.float32)

    gd = spec["grid"]
    periodic = tuple(spec["states"].index(s) for s in gd.get("periodic", []))
    grid = hj.Grid.from_lattice_parameters_and_boundary_conditions(
        hj.sets.Box(jnp.array(gd["lo"], jnp.float32), jnp.array(gd["hi"], jnp.float32)),
        tuple(gd["points"]), periodic_dims=periodic if periodic else None)
    dynamics = SpecDynamics()
    target = jnp.asarray(np.load(args.target).astype(np.float32))
    initial = jnp.asarray(np.load(args.initial).astype(np.float32))
    solver = spec.get("solver", {})
    accuracy = solver.get("accuracy", "high")
    horizon = float(solver.get("horizon", 20.0))
    settings = hj.SolverSettings.with_accuracy(
        accuracy, value_postprocessor=lambda _t, v: jnp.minimum(v, target),
        CFL_number=float(solver.get("cfl", 0.75)))
    started = time.perf_counter()
    hj.step(settings, dynamics, grid, 0.0, initial, -1e-3, progress_bar=False).block_until_ready()
    compile_s = time.perf_counter() - started
    load = hc.loadavg()
    started = time.perf_counter()
    values = hj.step(settings, dynamics, grid, 0.0, initial, -horizon, progress_bar=False).block_until_ready()
    seconds = time.perf_counter() - started
    np.save(args.save, np.asarray(values, dtype=np.float32))
    hc.emit({"seconds": seconds, "compile_seconds": compile_s, "loadavg_before": load,
             "peak_rss_kib": hc.vm_kib("VmHWM:"), "versions": {"jax": jax.__version__, "hj": hj.__version__}})


def run_hj(spec, solves_dir, listing):
    total, per = 0.0, []
    for s in listing["solves"]:
        k = s["solve"]
        cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", "--spec", str(spec), "--mode", s["mode"],
               "--initial", str(solves_dir / f"solve-{k}.initial.npy"),
               "--target", str(solves_dir / f"solve-{k}.target.npy"),
               "--save", str(solves_dir / f"solve-{k}.hj.npy"), "--reserve", str(listing["reserve"])]
        res = subprocess.run(cmd, capture_output=True, text=True, env=hc.hj_env())
        if res.returncode != 0:
            raise RuntimeError(f"hj worker failed: {res.stderr.strip()[-2000:]}")
        r = json.loads(res.stdout.strip().splitlines()[-1])
        r["solve"], r["mode"] = k, s["mode"]
        print(f"    hj solve {k} ({s['mode']}): {r['seconds']:.1f} s", file=sys.stderr, flush=True)
        per.append(r)
        total += r["seconds"]
    return {"seconds": total, "solves": per}


def median_of(lines, scenario):
    xs = [x["seconds"] for x in lines if x["scenario"] == scenario]
    return (statistics.median(xs), xs) if xs else (None, [])


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", default="acc,dubins")
    ap.add_argument("--runs", type=int, default=3, help="runs of hycbf's three scenarios (default 3)")
    ap.add_argument("--hj-runs", type=int, default=1, help="runs of hj_reachability's solves (default 1)")
    ap.add_argument("--hj-cases", default="acc,dubins", help="the cases hj_reachability runs (default: all)")
    ap.add_argument("--checkpoint-secs", type=float, default=10.0)
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    for a in ["--spec", "--mode", "--initial", "--target", "--save"]:
        ap.add_argument(a, help=argparse.SUPPRESS)
    ap.add_argument("--reserve", type=float, default=0.2, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        return worker(args)
    if not hc.in_venv():
        hc.ensure_venv()
        os.execv(str(hc.VENV_PY), [str(hc.VENV_PY), str(Path(__file__).resolve()), *sys.argv[1:]])
    if not EXAMPLE.exists():
        subprocess.run(["cargo", "build", "--release", "--example", "synth_bench"], cwd=ROOT, check=True)
    OUT.mkdir(parents=True, exist_ok=True)
    meta = {"date": time.strftime("%Y-%m-%d %H:%M %Z"), "cpus": os.cpu_count(), "runs": args.runs,
            "hj_runs": args.hj_runs, "loadavg_start": hc.loadavg(), "argv": sys.argv}
    results = []
    for name, spec, edit in [c for c in CASES if c[0] in args.cases.split(",")]:
        print(f"\n== {name}: {spec}, load {hc.loadavg()}", file=sys.stderr, flush=True)
        r = {"case": name, "spec": str(spec), "edit": edit, "hycbf": [], "hj": []}
        solves_dir = OUT / name / "solves"
        hj_runs = args.hj_runs if name in args.hj_cases.split(",") else 0
        listing = write_solves(spec, solves_dir) if hj_runs > 0 else None
        for i in range(max(args.runs, hj_runs)):
            if i < args.runs:
                lines = run_hycbf(spec, edit, 1, args.checkpoint_secs)
                r["hycbf"].extend(lines)
                print("  hycbf: " + ", ".join(f"{x['scenario']} {x['seconds']:.2f} s" for x in lines),
                      file=sys.stderr, flush=True)
            if i < hj_runs:
                h = run_hj(spec, solves_dir, listing)
                r["hj"].append(h)
                print(f"  hj: {h['seconds']:.1f} s", file=sys.stderr, flush=True)
        for scenario in ["cold", "edit", "stopped", "resumed"]:
            r[f"hycbf_{scenario}_median"], r[f"hycbf_{scenario}_seconds"] = median_of(r["hycbf"], scenario)
        if r["hj"]:
            r["hj_median"] = statistics.median(h["seconds"] for h in r["hj"])
            r["ratio_hj_over_hycbf_cold"] = r["hj_median"] / r["hycbf_cold_median"]
        results.append(r)
        (OUT / "results.json").write_text(json.dumps({"meta": meta, "results": results}, indent=1) + "\n")
    rows = ["| case | hycbf cold | one-guard edit | resumed after a stop at 60% | identical grids | hj same solves | "
            "ratio (cold) |", "|---|---|---|---|---|---|---|"]
    for r in results:
        same = all(x.get("identical_grids_to_cold") for x in r["hycbf"] if x["scenario"] == "resumed")
        hj = f"{r['hj_median']:.1f} s" if r.get("hj_median") else "not run"
        ratio = f"{r['ratio_hj_over_hycbf_cold']:.0f}x" if r.get("ratio_hj_over_hycbf_cold") else "-"
        rows.append(f"| {r['case']} | {r['hycbf_cold_median']:.2f} s | {r['hycbf_edit_median']:.2f} s | "
                    f"{r['hycbf_resumed_median']:.2f} s | {same} | {hj} | {ratio} |")
    md = "\n".join(rows) + "\n"
    (OUT / "results.md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""Side-by-side benchmark of hycbf's level-set solver against hj_reachability 0.7.0 (bench/README.md).

    python3 bench/hj_compare.py            # every case
    python3 bench/hj_compare.py --quick    # only ACC 36 x 51 x 51

For each case it solves the refinement of one transition of a spec, like for like: the same grid,
l = min(h_q, max(-g, h_q')), warm start min(h_q, l), value postprocessor B <- min(B, l) after every
RK step, accuracy, CFL 0.75, integration from t = 0 to t = -horizon, no early stopping. hycbf runs
as a subprocess of its release example (`examples/solve_bench.rs`, which also writes l and the warm
start so both sides solve the very same arrays); hj_reachability runs in a long-lived worker
subprocess of this script that compiles once (excluded from the timing) and then times one
`hj.step` per request. The two are alternated, `--runs` times each. Printed and written to
bench/out/results.json and bench/out/results.md: both median wall times, their ratio, ns per grid
point per RK stage, each process's peak resident memory (VmHWM), the step counts, and the agreement
of the refined grids (bench/gridcmp.py, hj's grid as the reference).

The script makes bench/.venv on first use and pip-installs hj-reachability 0.7.0, jax/jaxlib 0.10.2
(CPU), numpy and scipy into it; then it re-runs itself with the venv's python.
"""
import argparse
import functools
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

BENCH = Path(__file__).resolve().parent
ROOT = BENCH.parent
VENV = BENCH / ".venv"
VENV_PY = VENV / "bin" / "python"
OUT = BENCH / "out"
SPECS = BENCH / "specs"
REFERENCE = ROOT / "tests" / "data" / "acc"
EXAMPLE = ROOT / "target" / "release" / "examples" / "solve_bench"
PINS = ["hj-reachability==0.7.0", "jax==0.10.2", "jaxlib==0.10.2", "numpy", "scipy"]

# name, spec, transition, derived grid points (None: use the spec's), reference grid, quick?
CASES = [
    ("acc_36x51x51", REFERENCE / "spec.json", "0", None, REFERENCE / "hj_36x51x51" / "dry-ice.refined.npy", True),
    ("acc_71x61x61", REFERENCE / "spec_71x61x61.json", "0", None, REFERENCE / "hj_71x61x61" / "dry-ice.refined.npy", False),
    ("acc_71x101x101", REFERENCE / "spec.json", "0", [71, 101, 101], None, False),
    ("dubins_50x50x41x20", ROOT / "api" / "examples" / "dubins.json", "dry->wet", None, None, False),
]


# ------------------------------------------------------------------------------------------------
# Environment
# ------------------------------------------------------------------------------------------------

def in_venv():
    return Path(sys.prefix).resolve() == VENV.resolve()


def ensure_venv():
    """Creates bench/.venv with the pinned packages unless they are there already."""
    if not VENV_PY.exists():
        print(f"creating {VENV}", file=sys.stderr)
        subprocess.run([sys.executable, "-m", "venv", str(VENV)], check=True)
    probe = "import hj_reachability, jax, scipy, numpy; assert hj_reachability.__version__ == '0.7.0'"
    if subprocess.run([str(VENV_PY), "-c", probe], capture_output=True).returncode != 0:
        print(f"installing {' '.join(PINS)} into {VENV}", file=sys.stderr)
        subprocess.run([str(VENV_PY), "-m", "pip", "install", "-q", "--upgrade", "pip"], check=True)
        subprocess.run([str(VENV_PY), "-m", "pip", "install", "-q", *PINS], check=True)


def hj_env():
    """The worker's environment: JAX on the CPU, and any OpenBLAS core-type or cache-size overrides
    removed (they slow a current numpy down), in this subprocess only."""
    env = dict(os.environ)
    env.pop("OPENBLAS_CORETYPE", None)
    env.pop("OPENBLAS_L2_SIZE", None)
    env["JAX_PLATFORMS"] = "cpu"
    return env


def loadavg():
    try:
        return [float(x) for x in Path("/proc/loadavg").read_text().split()[:3]]
    except OSError:
        return []


def vm_kib(field):
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(field):
                return int(line.split()[1])
    except OSError:
        pass
    return None


# ------------------------------------------------------------------------------------------------
# Spec expressions in JAX (the worker)
# ------------------------------------------------------------------------------------------------

def expr_namespace(jnp):
    def vmin(*a):
        return functools.reduce(jnp.minimum, a)

    def vmax(*a):
        return functools.reduce(jnp.maximum, a)

    ns = {name: getattr(jnp, name) for name in
          ["sin", "cos", "tan", "sinh", "cosh", "tanh", "exp", "log", "sqrt", "abs", "floor", "ceil", "sign"]}
    ns.update({"asin": jnp.arcsin, "acos": jnp.arccos, "atan": jnp.arctan, "pow": jnp.power,
               "min": vmin, "max": vmax, "pi": float(jnp.pi), "e": float(jnp.e)})
    return ns


def compile_expr(src):
    """hycbf's expression syntax is Python's with `^` for powers."""
    return compile(str(src).replace("^", "**"), "<spec>", "eval")


def make_eval(spec, jnp):
    base = expr_namespace(jnp)
    base.update({k: float(v) for k, v in spec.get("params", {}).items()})

    def ev(code, state):
        ns = dict(base)
        ns.update({name: state[i] for i, name in enumerate(spec["states"])})
        return eval(code, {"__builtins__": {}}, ns)  # noqa: S307 - the spec is the benchmark's own input

    return ev


def worker(args):
    """Long-lived hj_reachability process: compile once, then one timed solve per `run` line."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    import hj_reachability as hj

    rss_import = vm_kib("VmRSS:")
    spec = json.loads(Path(args.spec).read_text())
    k = resolve_transition(spec, args.transition)
    t = spec["transitions"][k]
    mode = next(m for m in spec["modes"] if m["name"] == t["from"])
    n = len(spec["states"])
    ev = make_eval(spec, jnp)
    f_code = [compile_expr(e) for e in mode["f"]]
    g_code = [[compile_expr(e) for e in row] for row in mode["g"]]
    scalar = lambda e: float(eval(compile_expr(e), {"__builtins__": {}},  # noqa: S307
                                  {**expr_namespace(jnp), **spec.get("params", {})}))
    u_lo = jnp.array([scalar(e) for e in mode["u_min"]], dtype=jnp.float32)
    u_hi = jnp.array([scalar(e) for e in mode["u_max"]], dtype=jnp.float32)
    m = len(mode["u_min"])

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

    l_np = np.load(args.l).astype(np.float32)
    init_np = np.load(args.initial).astype(np.float32)
    if l_np.shape != grid.shape:
        raise SystemExit(f"l.npy has shape {l_np.shape}, the grid {grid.shape}")
    l_check = check_l(spec, t, grid, l_np, jnp, np)
    l = jnp.asarray(l_np)
    initial = jnp.asarray(init_np)

    solver = spec.get("solver", {})
    accuracy = solver.get("accuracy", "high")
    horizon = float(solver.get("horizon", 20.0))
    cfl = float(solver.get("cfl", 0.75))
    settings = hj.SolverSettings.with_accuracy(
        accuracy, value_postprocessor=lambda _t, v: jnp.minimum(v, l), CFL_number=cfl)
    stages = {"low": 1, "medium": 2, "high": 3, "very_high": 3}[accuracy]

    # hj_reachability's own time-step rule, replayed in float32 to count its steps.
    pmm = jax.vmap(lambda x: dynamics.partial_max_magnitudes(x, 0.0, 0.0, None))(grid.states.reshape(-1, n))
    bound = 1.0 / jnp.max(jnp.sum(pmm / jnp.array(grid.spacings), -1))
    dt = np.float32(np.float32(cfl) * np.float32(bound))
    tt, target, steps = np.float32(0.0), np.float32(-horizon), 0
    while abs(target - tt) > 0:
        tt = np.float32(tt + np.float32(np.sign(target - tt)) * min(dt, np.float32(abs(target - tt))))
        steps += 1

    def solve_once():
        out = hj.step(settings, dynamics, grid, 0.0, initial, -horizon, progress_bar=False)
        return out.block_until_ready()

    started = time.perf_counter()
    values = solve_once()
    compile_s = time.perf_counter() - started
    emit({"ready": True, "compile_plus_first_run_seconds": compile_s, "steps": steps, "dt": float(dt),
          "rk_stages": stages, "points": int(np.prod(grid.shape)), "rss_after_import_kib": rss_import,
          "l_check": l_check, "devices": [str(d) for d in jax.devices()],
          "versions": {"jax": jax.__version__, "hj_reachability": hj.__version__, "numpy": np.__version__}})
    for line in sys.stdin:
        cmd = line.strip()
        if cmd == "run":
            load = loadavg()
            started = time.perf_counter()
            values = solve_once()
            emit({"seconds": time.perf_counter() - started, "loadavg_before": load})
        elif cmd == "quit":
            np.save(args.save, np.asarray(values, dtype=np.float32))
            emit({"peak_rss_kib": vm_kib("VmHWM:"), "saved": args.save,
                  "finite": bool(np.isfinite(np.asarray(values)).all())})
            return


def check_l(spec, t, grid, l_np, jnp, np):
    """Where the local CBFs are the candidates themselves, rebuilds l from the spec's expressions in
    float64 and reports its largest difference from hycbf's l (a check that both sides pose the same
    problem; refined local CBFs are only available from hycbf)."""
    modes = {m["name"]: m for m in spec["modes"]}
    if modes[t["from"]].get("refine_cbf") or modes[t["to"]].get("refine_cbf") or not isinstance(t["guard"], str):
        return {"checked": False, "why": "a local CBF is itself a refinement (or the guard is a set description)"}
    states = np.asarray(grid.states, dtype=np.float64)
    ns = {name: getattr(np, name) for name in ["sin", "cos", "tan", "exp", "log", "sqrt", "abs", "sign"]}
    ns.update({"min": lambda *a: functools.reduce(np.minimum, a), "max": lambda *a: functools.reduce(np.maximum, a),
               "pi": np.pi})
    ns.update({k: float(v) for k, v in spec.get("params", {}).items()})
    ns.update({s: states[..., i] for i, s in enumerate(spec["states"])})
    ev = lambda e: np.broadcast_to(eval(compile_expr(e), {"__builtins__": {}}, ns), l_np.shape)  # noqa: S307
    h_q, h_n, g = ev(modes[t["from"]]["cbf"]), ev(modes[t["to"]]["cbf"]), ev(t["guard"])
    l_py = np.minimum(h_q, np.maximum(-g, h_n))
    diff = np.abs(l_py - l_np.astype(np.float64))
    return {"checked": True, "max_abs_diff": float(diff.max()),
            "max_rel_diff": float((diff / np.maximum(1.0, np.abs(l_py))).max())}


def emit(obj):
    print(json.dumps(obj), flush=True)


def resolve_transition(spec, which):
    ts = spec["transitions"]
    if str(which).isdigit():
        return int(which)
    names = [f"{x['from']}->{x['to']}" for x in ts]
    return names.index(which)


# ------------------------------------------------------------------------------------------------
# The driver
# ------------------------------------------------------------------------------------------------

def derived_spec(name, spec_path, points):
    """The spec with grid.points replaced, written to bench/specs/."""
    if points is None:
        return spec_path
    spec = json.loads(Path(spec_path).read_text())
    spec["grid"]["points"] = points
    SPECS.mkdir(parents=True, exist_ok=True)
    path = SPECS / f"{name}.json"
    path.write_text(json.dumps(spec, indent=2) + "\n")
    return path


def run_hycbf(spec, transition, out_dir):
    cmd = [str(EXAMPLE), str(spec), "--transition", transition, "--runs", "1", "--out", str(out_dir)]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"hycbf failed ({' '.join(cmd)}): {res.stderr.strip()}")
    lines = [json.loads(x) for x in res.stdout.splitlines() if x.startswith("{")]
    return next(x for x in lines if x.get("summary"))


def gridcmp(ref, cand):
    """bench/gridcmp.py's comparison of two .npy files (hj's or the reference grid first)."""
    import numpy as np
    from gridcmp import compare
    try:
        return compare(np.load(ref), np.load(cand))
    except ValueError as e:
        return {"error": str(e)}


def value_diff(ref_path, cand_path):
    """Value differences, overall and within 3 cells of the reference's zero level (the far field
    drifts near extrapolated edges, docs/method.md, so the overall maximum sits there)."""
    import numpy as np
    from gridcmp import NEAR_CELLS, zero_level_distance
    a, b = np.load(ref_path).astype(np.float64), np.load(cand_path).astype(np.float64)
    d = np.abs(a - b)
    near = zero_level_distance(a) <= NEAR_CELLS
    return {"max_abs_diff": float(d.max()), "p99_abs_diff": float(np.percentile(d, 99)),
            "max_abs_diff_near_zero": float(d[near].max()) if near.any() else None,
            "max_abs_value": float(np.abs(a).max())}


def run_case(case, runs):
    name, spec_path, transition, points, reference, _ = case
    spec = derived_spec(name, spec_path, points)
    out = OUT / name
    out.mkdir(parents=True, exist_ok=True)
    print(f"\n== {name}: {spec} (transition {transition}), load {loadavg()}", file=sys.stderr, flush=True)
    result = {"case": name, "spec": str(spec), "transition": transition, "loadavg_start": loadavg()}

    hy_runs, hj_runs = [], []
    hy = run_hycbf(spec, transition, out / "hycbf")
    hy_runs.append(hy)
    print(f"  hycbf run 1: {hy['median_seconds']:.3f} s ({hy['steps']} steps)", file=sys.stderr, flush=True)

    hj_save = out / "hj_refined.npy"
    proc = subprocess.Popen(
        [sys.executable, str(Path(__file__).resolve()), "--worker", "--spec", str(spec), "--transition", transition,
         "--l", str(out / "hycbf" / "l.npy"), "--initial", str(out / "hycbf" / "initial.npy"), "--save", str(hj_save)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=hj_env())

    def ask(cmd):
        proc.stdin.write(cmd + "\n")
        proc.stdin.flush()
        return read_worker()

    def read_worker():
        line = proc.stdout.readline()
        if not line:
            raise RuntimeError(f"the hj_reachability worker for {name} exited (code {proc.wait()})")
        return json.loads(line)

    try:
        ready = read_worker()
        print(f"  hj compile + first run: {ready['compile_plus_first_run_seconds']:.1f} s", file=sys.stderr, flush=True)
        for i in range(runs):
            if i > 0:
                hy = run_hycbf(spec, transition, out / "hycbf")
                hy_runs.append(hy)
                print(f"  hycbf run {i + 1}: {hy['median_seconds']:.3f} s", file=sys.stderr, flush=True)
            r = ask("run")
            hj_runs.append(r)
            print(f"  hj run {i + 1}: {r['seconds']:.2f} s (load {r['loadavg_before']})", file=sys.stderr, flush=True)
        final = ask("quit")
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()

    hy_s = [x["median_seconds"] for x in hy_runs]
    hj_s = [x["seconds"] for x in hj_runs]
    hy_med, hj_med = statistics.median(hy_s), statistics.median(hj_s)
    pts = hy["points"]
    result.update({
        "shape": hy["shape"], "points": pts, "accuracy": hy["accuracy"], "horizon": hy["horizon"], "cfl": hy["cfl"],
        "runs_each": runs,
        "hycbf": {"seconds": hy_s, "median_seconds": hy_med, "steps": hy["steps"], "rk_stages": hy["rk_stages"],
                  "dt": hy["dt"], "ns_per_point_per_stage": hy_med * 1e9 / (pts * hy["steps"] * hy["rk_stages"]),
                  "peak_rss_kib": max(x["peak_rss_kib"] or 0 for x in hy_runs), "threads": hy["threads"],
                  "local_cbf_prep_seconds": hy["local_cbf_prep_seconds"],
                  "loadavg_after": [x.get("loadavg_after") for x in hy_runs]},
        "hj": {"seconds": hj_s, "median_seconds": hj_med, "steps": ready["steps"], "rk_stages": ready["rk_stages"],
               "dt": ready["dt"],
               "ns_per_point_per_stage": hj_med * 1e9 / (pts * ready["steps"] * ready["rk_stages"]),
               "peak_rss_kib": final["peak_rss_kib"], "rss_after_import_kib": ready["rss_after_import_kib"],
               "compile_plus_first_run_seconds": ready["compile_plus_first_run_seconds"],
               "versions": ready["versions"], "devices": ready["devices"], "finite": final["finite"],
               "loadavg_before": [x["loadavg_before"] for x in hj_runs]},
        "ratio_hj_over_hycbf": hj_med / hy_med,
        "l_check": ready["l_check"],
        "agreement": gridcmp(hj_save, out / "hycbf" / "refined.npy"),
        "value_diff": value_diff(hj_save, out / "hycbf" / "refined.npy"),
        "loadavg_end": loadavg(),
    })
    if reference is not None and reference.exists():
        result["vs_reference"] = {
            "hycbf": gridcmp(reference, out / "hycbf" / "refined.npy"),
            "hj_here": gridcmp(reference, hj_save),
        }
    return result


def fmt_mib(kib):
    return f"{kib / 1024:.0f} MiB" if kib else "?"


def markdown(results, meta):
    head = ("| case | points | steps (hycbf / hj) | hycbf median | hj median | ratio | ns/pt/stage hycbf | "
            "ns/pt/stage hj | peak RSS hycbf | peak RSS hj | sign agree (disagreeing) | near-zero agree | "
            "max disagree cells | "
            "load (1 min) |")
    rows = [head, "|" + "---|" * 14]
    for r in results:
        if "error" in r:
            rows.append(f"| {r['case']} | failed: {r['error']} |" + " |" * 12)
            continue
        a, hy, hj = r["agreement"], r["hycbf"], r["hj"]
        loads = [x[0] for x in (hy["loadavg_after"] + hj["loadavg_before"]) if x]
        rows.append(
            f"| {r['case']} | {r['points']:,} | {hy['steps']} / {hj['steps']} | {hy['median_seconds']:.3f} s | "
            f"{hj['median_seconds']:.2f} s | {r['ratio_hj_over_hycbf']:.1f}x | {hy['ns_per_point_per_stage']:.1f} | "
            f"{hj['ns_per_point_per_stage']:.1f} | {fmt_mib(hy['peak_rss_kib'])} | {fmt_mib(hj['peak_rss_kib'])} | "
            f"{a.get('sign_agreement', float('nan')):.6f} ({round((1 - a.get('sign_agreement', 1)) * r['points'])} pts) | "
            f"{a.get('near_agreement') or float('nan'):.5f} | "
            f"{a.get('max_disagree_cells', float('nan')):.1f} | "
            f"{min(loads):.1f}-{max(loads):.1f} |")
    lines = [f"Measured {meta['date']} on {meta['cpus']} cores, {meta['runs']} alternating runs each "
             f"(median), JAX compile excluded; hj_reachability {meta.get('hj_version', '?')} on jax "
             f"{meta.get('jax_version', '?')} (CPU, float32). Ratio = hj median / hycbf median.", ""]
    return "\n".join(lines + rows) + "\n"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="only the ACC 36 x 51 x 51 case")
    ap.add_argument("--runs", type=int, default=3, help="timed runs of each solver per case (default 3)")
    ap.add_argument("--cases", help="comma-separated case names (default: all, or the quick one)")
    ap.add_argument("--no-dubins", action="store_true", help="skip the 4-D Dubins case")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--spec", help=argparse.SUPPRESS)
    ap.add_argument("--transition", help=argparse.SUPPRESS)
    ap.add_argument("--l", help=argparse.SUPPRESS)
    ap.add_argument("--initial", help=argparse.SUPPRESS)
    ap.add_argument("--save", help=argparse.SUPPRESS)
    args = ap.parse_args()

    if args.worker:
        return worker(args)
    if not in_venv():
        ensure_venv()
        os.execv(str(VENV_PY), [str(VENV_PY), str(Path(__file__).resolve()), *sys.argv[1:]])
    if args.runs < 1:
        raise SystemExit("--runs must be at least 1")
    if not EXAMPLE.exists():
        print("building the release example (cargo build --release --example solve_bench)", file=sys.stderr)
        subprocess.run(["cargo", "build", "--release", "--example", "solve_bench"], cwd=ROOT, check=True)

    cases = [c for c in CASES if c[5]] if args.quick else list(CASES)
    if args.cases:
        wanted = args.cases.split(",")
        cases = [c for c in CASES if c[0] in wanted]
    if args.no_dubins:
        cases = [c for c in cases if not c[0].startswith("dubins")]

    OUT.mkdir(parents=True, exist_ok=True)
    started = time.time()
    meta = {"date": time.strftime("%Y-%m-%d %H:%M %Z"), "cpus": os.cpu_count(), "runs": args.runs,
            "loadavg_start": loadavg(), "argv": sys.argv}
    results = []
    for case in cases:
        try:
            r = run_case(case, args.runs)
            meta.setdefault("hj_version", r["hj"]["versions"]["hj_reachability"])
            meta.setdefault("jax_version", r["hj"]["versions"]["jax"])
        except Exception as e:  # one failed case must not lose the others' results
            r = {"case": case[0], "error": str(e)}
        results.append(r)
        (OUT / "results.json").write_text(json.dumps({"meta": meta, "results": results}, indent=1) + "\n")
    meta["loadavg_end"] = loadavg()
    md = markdown(results, meta)
    (OUT / "results.json").write_text(json.dumps({"meta": meta, "results": results}, indent=1) + "\n")
    (OUT / "results.md").write_text(md)
    stamp = time.strftime("%Y%m%d-%H%M", time.localtime(started))
    (OUT / f"results-{stamp}.json").write_text((OUT / "results.json").read_text())
    (OUT / f"results-{stamp}.md").write_text(md)
    print(md)
    for r in results:
        if "error" in r:
            print(f"{r['case']} FAILED: {r['error']}", file=sys.stderr)
    return 1 if any("error" in r for r in results) else 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env bash
# The dashboard in a real headless Chromium: starts `hycbf serve` twice on free loopback ports with
# temporary databases (once open, once with a read-write and a read-only API key), then runs
# dashboard.test.mjs (node's test runner, playwright-core driving Debian's /usr/bin/chromium).
# Screenshots land in tests/browser/screenshots/. Needs `npm ci` in tests/browser first.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/../.." && pwd)"
bin="${HYCBF_BIN:-$root/target/debug/hycbf}"
if [ ! -x "$bin" ]; then
  (cd "$root" && cargo build --locked)
fi
if [ ! -d "$here/node_modules/playwright-core" ]; then
  echo "playwright-core is missing: run 'npm ci' in tests/browser" >&2
  exit 1
fi
export CHROMIUM="${CHROMIUM:-/usr/bin/chromium}"
if [ ! -x "$CHROMIUM" ]; then
  echo "no Chromium at $CHROMIUM: apt-get install -y chromium chromium-driver" >&2
  exit 1
fi

work="$(mktemp -d)"
pids=()
cleanup() {
  for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
  for p in "${pids[@]}"; do wait "$p" 2>/dev/null || true; done
  rm -rf "$work"
}
trap cleanup EXIT

# Starts a server with the given extra flags; sets `url` to its base URL once it listens.
url=""
start_server() {
  local name="$1"
  shift
  # Normal solver priority: under SCHED_IDLE (the default) a busy machine would starve the jobs.
  "$bin" serve --addr 127.0.0.1:0 --db "$work/$name.db" --workers 1 --solver-priority normal "$@" \
    >"$work/$name.out" 2>"$work/$name.err" &
  pids+=("$!")
  local pid=$!
  for _ in $(seq 1 300); do
    if grep -q 'listening on http://' "$work/$name.out" 2>/dev/null; then
      url="$(sed -n 's/.*listening on \(http:\/\/[^ ]*\).*/\1/p' "$work/$name.out" | head -1)"
      return 0
    fi
    if ! kill -0 "$pid" 2>/dev/null; then break; fi
    sleep 0.1
  done
  echo "the $name server did not start:" >&2
  cat "$work/$name.err" >&2
  return 1
}

start_server open
export HYCBF_URL="$url"
echo "open server at $HYCBF_URL"

# The keyed run needs `serve --api-key`; a binary without it cannot run that part.
if "$bin" serve --help 2>/dev/null | grep -q -- '--api-key'; then
  export HYCBF_RW_KEY="rw-$(od -An -N8 -tx1 /dev/urandom | tr -d ' \n')"
  export HYCBF_RO_KEY="ro-$(od -An -N8 -tx1 /dev/urandom | tr -d ' \n')"
  start_server keyed --api-key "rw:$HYCBF_RW_KEY" --api-key "ro:$HYCBF_RO_KEY"
  export HYCBF_KEYED_URL="$url"
  echo "keyed server at $HYCBF_KEYED_URL"
else
  echo "this binary has no --api-key flag: the keyed run is skipped" >&2
fi

export SCREENSHOTS="$here/screenshots"
mkdir -p "$SCREENSHOTS"
cd "$here"
status=0
node --test --test-concurrency=1 dashboard.test.mjs || status=$?
if [ "$status" -ne 0 ]; then
  echo "== server logs" >&2
  tail -n 30 "$work"/*.err >&2 || true
fi
exit "$status"

#!/usr/bin/env bash
# tests/api.sh: the HTTP API end to end with curl and jq, against the real binary.
#
# Starts `hycbf serve` on a free port with a temporary database, POSTs api/examples/acc.json,
# polls it to success, downloads a grid and checks its checksum, calls /filter, /filter/batch and
# /simulate, checks the error cases (400, 404, 409, 413, 415, 422 with path), cancels a running
# job, kills the server with SIGKILL in the middle of a job and restarts it to see that job
# finish, and stops the server with SIGTERM. Prints "api.sh: N passed, M failed"; exits non-zero
# on any failure.
#
# The store is a temporary SQLite file, or $HYCBF_API_DB when set (a URL of an empty PostgreSQL
# database, as .ci/run gives it: the script runs the same against both stores).
# The binary is $HYCBF_BIN, else the dev-profile target/debug/hycbf (built here if out of date).
# With the dev profile the ACC example takes about 3 s and the script's longer jobs (a finer copy
# of it) about 10 s; the whole script takes 15-30 s. HYCBF_BIN=target/release/hycbf works too.

set -u -o pipefail

ROOT=$(cd "$(dirname "$0")/.." && pwd)
if [[ -n "${HYCBF_BIN:-}" ]]; then
    BIN=$HYCBF_BIN
else
    # The dev-profile binary, brought up to date (a no-op after `cargo test`).
    (cd "$ROOT" && cargo build --quiet --bin hycbf) || { echo "api.sh: cannot build hycbf"; exit 1; }
    BIN=$ROOT/target/debug/hycbf
fi
for tool in curl jq; do
    command -v "$tool" >/dev/null || { echo "api.sh: $tool is required"; exit 1; }
done

WORK=$(mktemp -d "${TMPDIR:-/tmp}/hycbf-api.XXXXXX")
DB=${HYCBF_API_DB:-$WORK/hycbf.db}
PID=
BASE=
SERVERS=0
PASSED=0
FAILED=0

cleanup() {
    if [[ -n "$PID" ]] && kill -0 "$PID" 2>/dev/null; then
        kill -TERM "$PID" 2>/dev/null
        wait "$PID" 2>/dev/null
    fi
    if [[ "$FAILED" -gt 0 ]]; then
        echo "server logs kept in $WORK"
    else
        rm -rf "$WORK"
    fi
}
trap cleanup EXIT

ok() { PASSED=$((PASSED + 1)); echo "ok   $1"; }
fail() { FAILED=$((FAILED + 1)); echo "FAIL $1${2:+: $2}"; }
# check NAME COMMAND...: passes when the command succeeds.
check() {
    local name=$1
    shift
    if "$@"; then ok "$name"; else fail "$name" "$(head -c 400 "$WORK/body" 2>/dev/null)"; fi
}

start_server() {
    SERVERS=$((SERVERS + 1))
    local log=$WORK/server.$SERVERS.log
    "$BIN" --db "$DB" serve --addr 127.0.0.1:0 --workers 1 --job-stale-secs 2 >"$log" 2>&1 &
    PID=$!
    local i
    for i in $(seq 1 200); do
        BASE=$(sed -n 's/^hycbf listening on \(http:[^ ]*\)$/\1/p' "$log" | head -n 1)
        if [[ -n "$BASE" ]] && curl -sf "$BASE/healthz" >/dev/null; then
            return 0
        fi
        kill -0 "$PID" 2>/dev/null || break
        sleep 0.1
    done
    echo "api.sh: the server did not start:"
    cat "$log"
    exit 1
}

# req METHOD PATH [curl args...]: the body goes to $WORK/body, the status code to stdout.
req() {
    local method=$1 path=$2
    shift 2
    curl -s -o "$WORK/body" -w '%{http_code}' -X "$method" "$BASE$path" "$@"
}
post_json() { req POST "$1" -H 'Content-Type: application/json' --data-binary "@$2"; }
body() { jq -r "$1" "$WORK/body"; }

# wait_job JOB STATUS... [timeout seconds via WAIT_SECS]: polls until the job has one of the statuses.
wait_job() {
    local job=$1
    shift
    local deadline=$((SECONDS + ${WAIT_SECS:-300})) status
    while ((SECONDS < deadline)); do
        status=$(curl -s "$BASE/v1/jobs/$job" | jq -r .status)
        for s in "$@"; do
            [[ "$status" == "$s" ]] && return 0
        done
        sleep 0.1
    done
    echo "job $job is $status, expected one of $*" >&2
    return 1
}

ACC=$ROOT/api/examples/acc.json
# A finer copy of the ACC example (a longer job), under another name so its id differs.
variant() { jq --arg n "$1" '.name = $n | .grid.points = [54, 76, 76]' "$ACC" >"$WORK/$1.json"; echo "$WORK/$1.json"; }
LONG=$(variant acc-long)
KILL=$(variant acc-kill)

echo "api.sh: binary $BIN"
start_server
echo "api.sh: server at $BASE (database $(printf %s "$DB" | sed -E 's#(://[^:/@]+):[^@]*@#\1:***@#'))"

check "GET /healthz is 200" test "$(req GET /healthz)" = 200

# --- POST, poll, results -----------------------------------------------------------------------
started=$SECONDS
code=$(post_json /v1/automata "$ACC")
check "POST acc.json is 202" test "$code" = 202
ID=$(body .id)
JOB=$(body .job_id)
check "POST answers id, job_id and status queued" test -n "$ID" -a -n "$JOB" -a "$(body .status)" = queued
check "the job succeeds" wait_job "$JOB" succeeded
echo "     POST to succeeded: $((SECONDS - started)) s"

code=$(req GET "/v1/automata/$ID")
check "GET the automaton is 200 with its report" test "$code" = 200 -a "$(body '.report.shape | join("x")')" = 36x51x51
check "the report has the Theorem 2 checks" test "$(body '.report.theorem2.holds | type')" = boolean
code=$(req GET "/v1/jobs/$JOB")
check "GET the job: succeeded, fraction 1, one attempt" test "$code" = 200 -a "$(body '[.status, .progress.fraction, .attempts] | join(",")')" = "succeeded,1,1"

code=$(req GET "/v1/automata?limit=10")
check "the listing holds the automaton" test "$code" = 200 -a "$(body '.items[0].id')" = "$ID"

code=$(req GET "/v1/automata/$ID/grids")
check "the grid listing has 10 grids" test "$code" = 200 -a "$(body '.grids | length')" = 10
URL=$(body '.grids[] | select(.kind == "refined") | .url')
SUM=$(body '.grids[] | select(.kind == "refined") | .checksum')
headers=$WORK/headers
code=$(curl -s -D "$headers" -o "$WORK/refined.npy" -w '%{http_code}' "$BASE$URL")
check "the refined grid downloads" test "$code" = 200
check "the download is application/octet-stream" grep -qi '^content-type: application/octet-stream' "$headers"
check "the download is named dry-ice.refined.npy" grep -qi '^content-disposition: attachment; filename="dry-ice.refined.npy"' "$headers"
check "the file is a .npy of float32" bash -c "head -c 6 '$WORK/refined.npy' | grep -q NUMPY && head -c 128 '$WORK/refined.npy' | grep -q \"'descr': '<f4'\""
hl=$(od -An -tu2 -j8 -N2 "$WORK/refined.npy" | tr -d ' ')
got=$(tail -c +$((10 + hl + 1)) "$WORK/refined.npy" | sha256sum | cut -d' ' -f1)
check "the data matches the listed checksum" test "$got" = "$SUM"
check "the data has 36*51*51 float32 values" test "$(($(stat -c %s "$WORK/refined.npy") - 10 - hl))" = $((36 * 51 * 51 * 4))

echo '{"mode": "dry", "state": [50, 25, 60], "u_nom": [0]}' >"$WORK/q.json"
code=$(post_json "/v1/automata/$ID/filter" "$WORK/q.json")
check "/filter answers u, status and constraints" test "$code" = 200 -a "$(body '[(.u | length), (.constraints | length > 0)] | join(",")')" = "1,true"
check "/filter's status is one of the three" bash -c "jq -e '.status | IN(\"unchanged\", \"modified\", \"infeasible\")' '$WORK/body' >/dev/null"
echo '{"queries": [{"mode": "dry", "state": [50, 25, 60], "u_nom": [0]}, {"mode": "ice", "state": [110, 20, 40], "u_nom": [-100], "cbf": "local"}]}' >"$WORK/batch.json"
code=$(post_json "/v1/automata/$ID/filter/batch" "$WORK/batch.json")
check "/filter/batch answers two results in order" test "$code" = 200 -a "$(body '.results | length')" = 2 -a "$(body '.results[1].constraints[0].cbf')" = "local:ice"
echo '{"mode": "dry", "state": [0, 30, 80], "controller": "switch_aware", "nominal": ["0"], "dt": 0.05, "t_end": 5}' >"$WORK/sim.json"
code=$(post_json "/v1/automata/$ID/simulate" "$WORK/sim.json")
check "/simulate answers a trajectory and metrics" test "$code" = 200 -a "$(body '(.trajectory.t | length > 50) and (.metrics.violated | type == "boolean")')" = true

# --- The cache: the same spec again ------------------------------------------------------------
t=$(curl -s -o "$WORK/body" -w '%{http_code} %{time_total}' -X POST "$BASE/v1/automata" -H 'Content-Type: application/json' --data-binary "@$ACC")
check "re-POST of the finished spec is 200 with the same id and job" test "${t% *}" = 200 -a "$(body .id)" = "$ID" -a "$(body .job_id)" = "$JOB"
echo "     re-POST answered in ${t#* } s"
code=$(req GET "/v1/jobs/$JOB")
check "the re-POST ran nothing (one attempt)" test "$(body .attempts)" = 1

# --- Errors ------------------------------------------------------------------------------------
printf '{"name": "acc", "states": [' >"$WORK/cut.json"
code=$(post_json /v1/automata "$WORK/cut.json")
check "malformed JSON is 400 malformed_json" test "$code" = 400 -a "$(body .error.code)" = malformed_json
code=$(req POST /v1/automata --data-binary "@$ACC")
check "a body without Content-Type: application/json is 415" test "$code" = 415 -a "$(body .error.code)" = unsupported_media_type
code=$(req POST /v1/automata -H 'Content-Type: text/plain' --data-binary "@$ACC")
check "a text/plain body is 415" test "$code" = 415
head -c $((3 * 1024 * 1024)) /dev/zero | tr '\0' ' ' >"$WORK/big.json"
code=$(post_json /v1/automata "$WORK/big.json")
check "a 3 MiB body is 413 payload_too_large" test "$code" = 413 -a "$(body .error.code)" = payload_too_large
jq '.modes[0].f[1] = "-(0.3 + 15*w)/m"' "$ACC" >"$WORK/bad.json"
code=$(post_json /v1/automata "$WORK/bad.json")
check "an unknown name is 422 invalid_spec at /modes/0/f/1" test "$code" = 422 -a "$(body '[.error.code, .error.path, .error.kind] | join(" ")')" = "invalid_spec /modes/0/f/1 unknown_name"
code=$(req GET /v1/automata/ffffffffffffffffffffffff)
check "an unknown automaton is 404" test "$code" = 404 -a "$(body .error.code)" = not_found
code=$(req GET /v1/jobs/jnothing)
check "an unknown job is 404" test "$code" = 404
echo '{"mode": "dry", "state": [50, 25], "u_nom": [0]}' >"$WORK/q2.json"
code=$(post_json "/v1/automata/$ID/filter" "$WORK/q2.json")
check "a wrong state dimension is 422 at /state" test "$code" = 422 -a "$(body '.error.path')" = /state
echo '{"mode": "dry", "state": [500, 25, 60], "u_nom": [0]}' >"$WORK/q3.json"
code=$(post_json "/v1/automata/$ID/filter" "$WORK/q3.json")
check "a state outside the grid is 422 outside_grid at /state/0" test "$code" = 422 -a "$(body '[.error.code, .error.path] | join(" ")')" = "outside_grid /state/0"

# --- A long job: 409 before success, cancel within a second -------------------------------------
code=$(post_json /v1/automata "$LONG")
LONG_ID=$(body .id)
LONG_JOB=$(body .job_id)
check "POST the long job is 202" test "$code" = 202
code=$(post_json "/v1/automata/$LONG_ID/filter" "$WORK/q.json")
check "/filter before success is 409 not_ready" test "$code" = 409 -a "$(body .error.code)" = not_ready
code=$(req GET "/v1/automata/$LONG_ID/modes/dry/grids/safe")
check "a grid before success is 409 not_ready" test "$code" = 409
check "the long job starts running" wait_job "$LONG_JOB" running
sleep 0.5
t=$(curl -s -o "$WORK/body" -w '%{http_code} %{time_total}' -X DELETE "$BASE/v1/jobs/$LONG_JOB")
check "DELETE the running job is 200 cancelled" test "${t% *}" = 200 -a "$(body .status)" = cancelled
check "the worker stopped within a second" awk -v t="${t#* }" 'BEGIN { exit !(t < 1.0) }'
echo "     cancel answered in ${t#* } s"

# --- SIGKILL in the middle of a job, then a restart ---------------------------------------------
code=$(post_json /v1/automata "$KILL")
KILL_JOB=$(body .job_id)
KILL_ID=$(body .id)
check "POST the job to interrupt is 202" test "$code" = 202
check "it starts running" wait_job "$KILL_JOB" running
deadline=$((SECONDS + 60))
while ((SECONDS < deadline)); do
    f=$(curl -s "$BASE/v1/jobs/$KILL_JOB" | jq -r .progress.fraction)
    awk -v f="$f" 'BEGIN { exit !(f > 0.05) }' && break
    sleep 0.1
done
kill -KILL "$PID"
wait "$PID" 2>/dev/null
ok "the server was killed with SIGKILL at progress $f"
start_server
echo "     restarted at $BASE"
code=$(req GET "/v1/jobs/$KILL_JOB")
check "after the restart the job is still there" test "$code" = 200 -a "$(body .status)" != succeeded
WAIT_SECS=600 check "the interrupted job runs again and succeeds" wait_job "$KILL_JOB" succeeded failed
code=$(req GET "/v1/jobs/$KILL_JOB")
check "it succeeded on its second attempt" test "$(body '[.status, .attempts] | join(",")')" = "succeeded,2"
code=$(req GET "/v1/automata/$KILL_ID/grids")
check "its grids are served" test "$code" = 200 -a "$(body '.grids | length')" = 10
code=$(req GET "/v1/automata/$ID")
check "the first automaton survived the crash" test "$code" = 200 -a "$(body .status)" = succeeded

code=$(req GET /metrics)
check "/metrics counts requests and jobs" bash -c "grep -q '^hycbf_http_requests_total{method=\"GET\",route=\"/v1/jobs/{id}\",status=\"200\"}' '$WORK/body' && grep -q '^hycbf_jobs{status=\"succeeded\"} 2' '$WORK/body' && grep -q '^hycbf_job_queue_depth 0' '$WORK/body'"
code=$(req GET /openapi.json)
check "/openapi.json is the document in api/" bash -c "cmp -s '$WORK/body' '$ROOT/api/openapi.json'"

# --- Graceful shutdown -------------------------------------------------------------------------
kill -TERM "$PID"
stopped=no
for i in $(seq 1 100); do
    if ! kill -0 "$PID" 2>/dev/null; then stopped=yes; break; fi
    sleep 0.1
done
wait "$PID" 2>/dev/null
rc=$?
PID=
check "SIGTERM stops the server within 10 s with exit 0" test "$stopped" = yes -a "$rc" = 0

echo "api.sh: $PASSED passed, $FAILED failed"
[[ "$FAILED" -eq 0 ]]

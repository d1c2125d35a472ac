#!/usr/bin/env bash
# bench/replica_load.sh: /filter on an answer-only replica (PostgreSQL store) against /filter on
# a SQLite server, measured in the same run: `hycbf-tools bench-load` against each, alternated
# (the order swapped every run, so that a drift of the machine's load favours neither), RUNS times
# (default 5), on the idle servers. Prints each run's report and, at the end, the
# medians of requests per second and p50 / p99 latency for /filter and the /filter/batch p50.
#
#   bash bench/replica_load.sh                 # the dev-profile binaries under target/debug
#   BIN_DIR=target/release RUNS=5 bash bench/replica_load.sh
#
# Needs PostgreSQL's server binaries (/usr/lib/postgresql/*/bin); a throw-away cluster on a free
# loopback port is started (as the `postgres` user when run as root) and deleted at the end.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN_DIR=${BIN_DIR:-target/debug}
RUNS=${RUNS:-5}
SECONDS_PER_PHASE=${SECONDS_PER_PHASE:-8}
CONNECTIONS=${CONNECTIONS:-8}
HYCBF=$BIN_DIR/hycbf
TOOLS=$BIN_DIR/hycbf-tools
WORK=$(mktemp -d "${TMPDIR:-/tmp}/hycbf-replica-load.XXXXXX")
PG_BIN=$(ls -d /usr/lib/postgresql/*/bin | sort -V | tail -n 1)
as_pg() { if [ "$(id -u)" = 0 ]; then su postgres -s /bin/sh -c "$1"; else sh -c "$1"; fi; }
[ "$(id -u)" = 0 ] && chown postgres "$WORK"
PIDS=()
cleanup() {
  for p in "${PIDS[@]}"; do kill -TERM "$p" 2>/dev/null || true; done
  wait 2>/dev/null || true
  as_pg "'$PG_BIN/pg_ctl' -D '$WORK/pg' -m fast stop" >/dev/null 2>&1 || true
  rm -rf "$WORK"
}
trap cleanup EXIT
PORT=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
as_pg "'$PG_BIN/initdb' -D '$WORK/pg' -U postgres --auth=trust -E UTF8 --locale=C" >/dev/null
as_pg "'$PG_BIN/pg_ctl' -D '$WORK/pg' -l '$WORK/pg.log' -w -o '-p $PORT -k $WORK -c listen_addresses=127.0.0.1' start" >/dev/null
"$PG_BIN/createdb" -h 127.0.0.1 -p "$PORT" -U postgres hycbf
PG_URL="postgres://postgres@127.0.0.1:$PORT/hycbf"

# serve NAME DB ARGS...: starts `hycbf serve`, sets ADDR_<NAME> to its address.
serve() {
  local name=$1 db=$2
  shift 2
  "$HYCBF" --db "$db" serve --addr 127.0.0.1:0 "$@" >"$WORK/$name.out" 2>"$WORK/$name.log" &
  PIDS+=($!)
  local addr=""
  for _ in $(seq 1 300); do
    addr=$(sed -n 's#^hycbf listening on http://##p' "$WORK/$name.out" | head -n 1)
    [ -n "$addr" ] && break
    sleep 0.1
  done
  [ -n "$addr" ] || { echo "$name did not start:"; cat "$WORK/$name.log"; exit 1; }
  printf -v "ADDR_$name" '%s' "$addr"
}
serve sqlite "$WORK/sqlite.db" --workers 1
serve worker "$PG_URL" --workers 1
serve replica "$PG_URL" --workers 0
echo "replica_load: SQLite server $ADDR_sqlite; PostgreSQL worker $ADDR_worker and replica $ADDR_replica ($("$PG_BIN/postgres" --version))"

load() {
  "$TOOLS" bench-load --addr "$1" --spec api/examples/acc.json --seconds "$SECONDS_PER_PHASE" \
    --connections "$CONNECTIONS" --during-job false --reposts 10 --batch-requests 30
}
for run in $(seq 1 "$RUNS"); do
  order="sqlite replica"
  [ $((run % 2)) = 0 ] && order="replica sqlite"
  for target in $order; do
    var="ADDR_$target"
    echo "== run $run: $target (${!var})"
    load "${!var}" | tee "$WORK/run-$run-$target.txt"
  done
done

median() { sort -g | awk '{a[NR]=$1} END {m = (NR % 2) ? a[(NR + 1) / 2] : (a[NR / 2] + a[NR / 2 + 1]) / 2; print m}'; }
echo
echo "== medians of $RUNS runs (/filter: $CONNECTIONS connections, $SECONDS_PER_PHASE s a run; batch: 1000 queries)"
for target in sqlite replica; do
  rps=$(grep -h '^/filter ' "$WORK"/run-*-"$target".txt | awk '{print $2}' | median)
  p50=$(grep -h '^/filter ' "$WORK"/run-*-"$target".txt | sed -E 's/.* p50 ([0-9.]+) ms.*/\1/' | median)
  p99=$(grep -h '^/filter ' "$WORK"/run-*-"$target".txt | sed -E 's/.* p99 ([0-9.]+) ms.*/\1/' | median)
  bp50=$(grep -h '^/filter/batch ' "$WORK"/run-*-"$target".txt | sed -E 's/.* p50 ([0-9.]+) ms.*/\1/' | median)
  echo "$target: /filter $rps req/s, p50 $p50 ms, p99 $p99 ms; /filter/batch p50 $bp50 ms"
done

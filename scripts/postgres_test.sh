#!/usr/bin/env bash
# Run the platform's database tests (the `postgresql` cases of tests/test_store.py,
# test_queue.py, test_results.py, test_worker.py) against a throwaway PostgreSQL server.
#
#   scripts/postgres_test.sh            # installs Debian's postgresql if missing (needs root)
#   scripts/postgres_test.sh -x -v      # extra arguments go to pytest
#
# The server is private to this script: its own data directory under /tmp, TCP on
# 127.0.0.1:$TASRP_PG_PORT (default 54329) with password authentication, stopped and
# deleted on exit. The test role's password is a throwaway, never reused.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-.venv/bin/python}
PORT=${TASRP_PG_PORT:-54329}

if ! compgen -G "/usr/lib/postgresql/*/bin/initdb" >/dev/null; then
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq postgresql >/dev/null
fi
BIN=$(dirname "$(printf '%s\n' /usr/lib/postgresql/*/bin/initdb | sort -V | tail -n 1)")
"$PYTHON" -c "import psycopg" 2>/dev/null || "$PYTHON" -m pip install --quiet "psycopg[binary]>=3.1"

DATA=$(mktemp -d /tmp/tasrp-pg.XXXXXX)
if [ "$(id -u)" = 0 ]; then
  chown postgres "$DATA"
  as_server() { runuser -u postgres -- "$@"; }
else
  as_server() { "$@"; }
fi
cleanup() {
  as_server "$BIN/pg_ctl" -D "$DATA/data" -m immediate stop >/dev/null 2>&1 || true
  rm -rf "$DATA"
}
trap cleanup EXIT

as_server "$BIN/initdb" -D "$DATA/data" -U postgres --auth-local=trust \
  --auth-host=scram-sha-256 >/dev/null
as_server "$BIN/pg_ctl" -D "$DATA/data" -l "$DATA/server.log" -w \
  -o "-p $PORT -k $DATA -c listen_addresses=127.0.0.1 -c fsync=off" start >/dev/null
as_server "$BIN/psql" -q -h "$DATA" -p "$PORT" -U postgres -v ON_ERROR_STOP=1 \
  -c "CREATE ROLE tasrp LOGIN PASSWORD 'tasrp-test-only'" \
  -c "CREATE DATABASE tasrp_test OWNER tasrp"

export TASRP_TEST_POSTGRES_URL="postgresql+psycopg://tasrp:tasrp-test-only@127.0.0.1:$PORT/tasrp_test"
tests=()
for file in tests/test_store.py tests/test_queue.py tests/test_results.py tests/test_worker.py; do
  [ -f "$file" ] && tests+=("$file")
done
JAX_PLATFORMS=cpu "$PYTHON" -m pytest -q -p no:cacheprovider "${tests[@]}" -k postgresql "$@"

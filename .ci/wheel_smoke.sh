#!/usr/bin/env bash
# The wheel as a new user gets it: build it from the checkout's files, install it into a fresh venv outside
# the checkout, and from an empty working directory run what the README runs first: `rlqopt migrate`,
# `workload tpch-data`, `serve` + GET /healthz, and one query through the proxy with psql. Then check that
# the wheel holds its assets (sql/, the JSON files) and that nothing was written into site-packages; last, a
# wheel built without a compiler (CC=false) installs, and the installed package imports without the C relay
# (tests/test_proxy_build.py relays through the Python one).
#
# Needs PostgreSQL at $RLQOPT_SMOKE_PG (default postgresql://postgres@127.0.0.1:5432, trust auth): a
# throwaway database is created there and dropped afterwards. Dependencies resolve through the machine's
# pip configuration. Run by .ci/run after `make test`.
set -euo pipefail

repo="$(cd "$(dirname "$0")/.." && pwd)"
pg="${RLQOPT_SMOKE_PG:-postgresql://postgres@127.0.0.1:5432}"
build_python="${PYTHON:-$repo/.venv/bin/python}"
[ -x "$build_python" ] || build_python=python3
psql_bin="$(command -v psql || echo /usr/lib/postgresql/15/bin/psql)"
tmp="$(mktemp -d "${TMPDIR:-/tmp}/rlqopt-wheel-smoke.XXXXXX")"
db="rlqopt_wheel_smoke_$$"
serve_pid=""
start=$SECONDS

step() { printf '[wheel-smoke %4ds] %s\n' "$((SECONDS - start))" "$*"; }
fail() { printf '[wheel-smoke] FAILED: %s\n' "$*" >&2; exit 1; }
cleanup() {
  if [ -n "$serve_pid" ] && kill -0 "$serve_pid" 2>/dev/null; then
    kill -INT "$serve_pid" 2>/dev/null || true
    for _ in $(seq 1 60); do kill -0 "$serve_pid" 2>/dev/null || break; sleep 0.5; done
    kill -KILL "$serve_pid" 2>/dev/null || true
  fi
  "$psql_bin" "$pg/postgres" -qc "DROP DATABASE IF EXISTS $db" >/dev/null 2>&1 || true
  rm -rf "$tmp"
}
trap cleanup EXIT
# pip, without the lines this machine's index configuration adds for every package ("Location ... is ignored").
pip_quiet() {
  local out status=0
  out="$("$@" 2>&1)" || status=$?
  [ -z "$out" ] || grep -v "^WARNING: Location '.*' is ignored" <<<"$out" || true
  return "$status"
}

# The files git would commit (tracked, and new ones not ignored), so no build/ or .so left in the checkout
# leaks into the wheel; the C relay is compiled afresh when a compiler is there.
step "copying the checkout's files"
mkdir -p "$tmp/src" "$tmp/dist" "$tmp/work" "$tmp/xdg"
(cd "$repo" && git ls-files -z --cached --others --exclude-standard \
  | tar --null --ignore-failed-read -T - -cf - 2>/dev/null) | tar -xf - -C "$tmp/src"
cp -a "$tmp/src" "$tmp/src-nocc"  # untouched by the first build (an in-tree build/ would hold the compiled relay)

step "building the wheel"
pip_quiet "$build_python" -m pip wheel --no-deps --quiet --disable-pip-version-check -w "$tmp/dist" "$tmp/src"
wheel="$(ls "$tmp"/dist/rlqopt-*.whl)"

step "checking the wheel holds every asset: $(basename "$wheel")"
(cd "$repo" && git ls-files sql workloads/job/splits.json workloads/imdb/job_filters.json) >"$tmp/assets.txt"
"$build_python" - "$wheel" "$tmp/assets.txt" <<'EOF'
import sys, zipfile
names = set(zipfile.ZipFile(sys.argv[1]).namelist())
wanted = {"rlqopt/" + n for n in open(sys.argv[2]).read().split()}  # the checkout's paths, in the namespace
missing = sorted(wanted - names)
assert not missing, f"the wheel lacks {missing}"
data = sorted(n for n in names if n.split("/")[0] in ("data", "docs", "tests"))
assert not data, f"the wheel ships {data[:5]}"
assert len(names) == len(zipfile.ZipFile(sys.argv[1]).namelist()), "the wheel holds a file twice"
links = [i.filename for i in zipfile.ZipFile(sys.argv[1]).infolist() if (i.external_attr >> 16) & 0o170000 == 0o120000]
assert not links, f"the wheel holds symlinks {links[:5]}"
tops = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
assert tops == {"rlqopt"}, f"the wheel installs {sorted(tops)}, not only rlqopt"
print(f"  {len(wanted)} assets present (sql/: {sum(n.startswith('rlqopt/sql/') for n in names)} files)")
EOF

step "installing it into a fresh venv"
t0=$SECONDS
"$build_python" -m venv "$tmp/venv"
pip_quiet "$tmp/venv/bin/pip" install --quiet --disable-pip-version-check "$wheel"
install_s=$((SECONDS - t0))
step "installed in ${install_s}s"
rlqopt="$tmp/venv/bin/rlqopt"
site="$("$tmp/venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"

# A clean slate: no settings from the caller's environment, the user data directory inside $tmp, and a
# working directory that is not the checkout (the checkout's packages must not be importable from it).
for var in $(env | grep -o '^RLQOPT_[A-Z_]*' || true); do unset "$var"; done
unset PYTHONPATH
export XDG_DATA_HOME="$tmp/xdg" PYTHONUNBUFFERED=1 COLUMNS=400
cd "$tmp/work"
where="$("$tmp/venv/bin/python" -c 'import rlqopt.server as s; print(s.__file__)')"
case "$where" in "$site"/rlqopt/*) ;; *) fail "rlqopt.server is imported from $where, not the venv's $site/rlqopt" ;; esac
# The old top-level names are not installed: only the namespace is.
old="$("$tmp/venv/bin/python" -c 'import importlib.util as u; print(*(n for n in "server optimizer cleaning connectors workloads rl sim sql bench".split() if u.find_spec(n)))')"
[ -z "$old" ] || fail "importable outside the rlqopt namespace: $old"

step "rlqopt migrate (database $db)"
"$psql_bin" "$pg/postgres" -v ON_ERROR_STOP=1 -qc "CREATE DATABASE $db"
jobs_dsn="$pg/$db"
"$rlqopt" migrate --jobs-dsn "$jobs_dsn" | tee "$tmp/migrate.log"
expected="$(grep -c '^sql/migrations/.*\.sql$' "$tmp/assets.txt")"
applied="$("$psql_bin" "$jobs_dsn" -Atc 'SELECT count(*) FROM rlqopt.schema_migrations')"
[ "$applied" = "$expected" ] || fail "$applied migrations applied, the wheel has $expected"
again="$("$rlqopt" migrate --jobs-dsn "$jobs_dsn")"
[[ "$again" == *"up to date"* ]] || fail "a second migrate said: $again"
# Without its migrations an install must fail loudly, never report that it applied nothing.
mv "$site/rlqopt/sql/migrations" "$tmp/migrations.away"
if "$rlqopt" migrate --jobs-dsn "$jobs_dsn" >"$tmp/missing.log" 2>&1; then fail "migrate succeeded with no migrations"; fi
grep -q "no migrations" "$tmp/missing.log" || fail "migrate without migrations said: $(cat "$tmp/missing.log")"
mv "$tmp/migrations.away" "$site/rlqopt/sql/migrations"

step "rlqopt workload tpch-data --sf 0.01"
"$rlqopt" workload tpch-data --sf 0.01 --engine duckdb --database "$tmp/t.duckdb"

step "rlqopt serve"
read -r api_port < <("$tmp/venv/bin/python" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
"$rlqopt" serve --backend duckdb --database "$tmp/t.duckdb" --jobs-dsn "$jobs_dsn" --port "$api_port" \
  --proxy-port 0 >"$tmp/serve.log" 2>&1 &
serve_pid=$!
"$tmp/venv/bin/python" - "http://127.0.0.1:$api_port/healthz" "$serve_pid" <<'EOF' || { cat "$tmp/serve.log"; fail "no /healthz"; }
import json, os, sys, time, urllib.request
deadline = time.monotonic() + 120
while True:
    try:
        with urllib.request.urlopen(sys.argv[1], timeout=5) as resp:
            print(f"  GET /healthz: {resp.status} {json.loads(resp.read())}")
            break
    except OSError:
        os.kill(int(sys.argv[2]), 0)  # raises once serve has exited
        if time.monotonic() > deadline:
            raise
        time.sleep(0.5)
EOF

step "one query through the proxy, with the printed psql line"
line="$(grep -o 'PGPASSWORD=[^ ]* psql -h 127\.0\.0\.1 -p [0-9]* -U [^ ]*' "$tmp/serve.log" | head -1)"
[ -n "$line" ] || { cat "$tmp/serve.log"; fail "serve printed no psql line"; }
password="${line#PGPASSWORD=}"; password="${password%% *}"
proxy_port="$(sed -E 's/.* -p ([0-9]+) .*/\1/' <<<"$line")"
rows="$(PGPASSWORD="$password" "$psql_bin" -h 127.0.0.1 -p "$proxy_port" -U postgres -Atc \
  "SELECT count(*) FROM supplier, nation, region WHERE s_nationkey = n_nationkey AND n_regionkey = r_regionkey")"
[ "$rows" = "100" ] || fail "the 3-way join through the proxy returned '$rows', not the 100 suppliers of sf 0.01"
echo "  psql through the proxy on port $proxy_port: $rows rows joined"

step "checking where the data went"
inside="$(find "$site" -maxdepth 2 \( -name data -o -name models -o -name '*.duckdb' -o -name 'tpch-sf*' \) -print)"
[ -z "$inside" ] || fail "written into site-packages: $inside"
[ -d "$XDG_DATA_HOME/rlqopt" ] || fail "nothing in the user data directory $XDG_DATA_HOME/rlqopt"
echo "  user data directory: $(cd "$XDG_DATA_HOME/rlqopt" && ls | tr '\n' ' ')"

step "a wheel built without a compiler (CC=false): it builds, and the installed package runs without the C relay"
CC=false pip_quiet "$build_python" -m pip wheel --no-deps --quiet --disable-pip-version-check -w "$tmp/dist-nocc" \
  "$tmp/src-nocc"
nocc="$(ls "$tmp"/dist-nocc/rlqopt-*.whl 2>/dev/null)" || fail "CC=false built no wheel"
"$build_python" - "$nocc" <<'EOF'
import sys, zipfile
built = [n for n in zipfile.ZipFile(sys.argv[1]).namelist() if n.startswith("rlqopt/server/proxy/_relay") and n.endswith(".so")]
assert not built, f"CC=false still built {built}"
EOF
pip_quiet "$tmp/venv/bin/pip" install --quiet --no-deps --force-reinstall --disable-pip-version-check "$nocc"
"$tmp/venv/bin/python" -c "from rlqopt.server.proxy import offload; assert offload.UNAVAILABLE; print('  ' + offload.UNAVAILABLE)" \
  || fail "the wheel built without a compiler still has the C relay"

step "passed (install ${install_s}s)"

#!/usr/bin/env bash
# Take a fresh Debian/Ubuntu machine (Python 3.10-3.12) from a clone of this
# repository to a working taichi-cbr, then run one job.
#
#   bash scripts/bootstrap.sh setup              set up only
#   bash scripts/bootstrap.sh test [pytest args] set up, then run the test suite (a worker per core)
#   bash scripts/bootstrap.sh demo [run args]    set up, then run the demo job
#
# Environment:
#   PYTHON           interpreter to build the venv with (default: first of
#                    python3.12, python3.11, python3.10, python3 that is 3.10-3.12)
#   TAICHI_CBR_VENV  virtual environment location (default: <repo>/.venv)
#
# Set-up is idempotent: a second run checks the system libraries and the venv
# and skips pip when pyproject.toml has not changed since the last install.
set -euo pipefail

usage() {
    cat >&2 <<'EOF'
usage: bash scripts/bootstrap.sh JOB [args...]

jobs:
  setup              set up the system libraries, venv and package only
  test [args...]     set up, then run: python -m pytest -q -n auto --dist loadfile [args...]
  demo [args...]     set up, then run: taichi-cbr run --specimen gradation-one
                     --preset fast --seed 1 --out runs/demo [args...]

environment: PYTHON (interpreter), TAICHI_CBR_VENV (venv dir, default <repo>/.venv)
EOF
}

log() { printf '[bootstrap] %s\n' "$*"; }
die() {
    printf '[bootstrap] ERROR: %s\n' "$*" >&2
    exit 1
}

# ---------------------------------------------------------------- arguments
# Validate the job name before any set-up work, so a typo fails fast.
if [[ $# -lt 1 ]]; then
    usage
    exit 2
fi
JOB="$1"
shift
case "$JOB" in
    setup | test | demo) ;;
    -h | --help | help)
        usage
        exit 0
        ;;
    *)
        printf '[bootstrap] unknown job: %s\n' "$JOB" >&2
        usage
        exit 2
        ;;
esac

REPO_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$REPO_ROOT"
VENV="${TAICHI_CBR_VENV:-$REPO_ROOT/.venv}"
MARKER="$VENV/.taichi_cbr_installed"
START_SECONDS=$SECONDS

is_root() { [[ "$(id -u)" == 0 ]]; }

APT_UPDATED=0
apt_install() {
    # apt_install PKG... (root only; caller checks)
    if [[ $APT_UPDATED == 0 ]]; then
        log "apt-get update"
        apt-get update -qq || die "apt-get update failed"
        APT_UPDATED=1
    fi
    log "apt-get install $*"
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "$@"
}

# ------------------------------------------------------------ 1. find python
# Prints "MAJOR.MINOR" and succeeds if the interpreter is 3.10-3.12.
python_version_ok() {
    "$1" -c 'import sys
v = sys.version_info[:2]
print("%d.%d" % v)
sys.exit(0 if (3, 10) <= v <= (3, 12) else 1)' 2>/dev/null
}

find_python() {
    local cand ver=""
    if [[ -n "${PYTHON:-}" ]]; then
        command -v "$PYTHON" >/dev/null 2>&1 || die "PYTHON=$PYTHON: not found"
        if ver="$(python_version_ok "$PYTHON")"; then
            PY="$(command -v "$PYTHON")"
            PY_VER="$ver"
            return 0
        fi
        if [[ -n "$ver" ]]; then
            die "PYTHON=$PYTHON is Python $ver; taichi_cbr needs Python 3.10-3.12"
        fi
        die "PYTHON=$PYTHON does not run (\"$PYTHON -c 'import sys'\" failed)"
    fi
    for cand in python3.12 python3.11 python3.10 python3; do
        command -v "$cand" >/dev/null 2>&1 || continue
        # Run it: a pyenv shim exists even when that version is not installed.
        if ver="$(python_version_ok "$cand")"; then
            PY="$(command -v "$cand")"
            PY_VER="$ver"
            return 0
        fi
    done
    die "no Python 3.10-3.12 found (tried python3.12 python3.11 python3.10 python3); install one (e.g. sudo apt-get install python3 python3-venv) or set PYTHON=/path/to/python3.X"
}

# -------------------------------------------------------- 2. system libraries
LDCACHE=""
load_ldcache() {
    local ldc
    LDCACHE=""
    for ldc in ldconfig /sbin/ldconfig /usr/sbin/ldconfig; do
        if command -v "$ldc" >/dev/null 2>&1; then
            # Capture first: `ldconfig -p | grep -q` can SIGPIPE under pipefail.
            LDCACHE="$("$ldc" -p 2>/dev/null || true)"
            return 0
        fi
    done
}

have_lib() {
    local name="$1" dir multiarch=""
    if [[ "$LDCACHE" == *"$name "* ]]; then
        return 0
    fi
    if command -v dpkg-architecture >/dev/null 2>&1; then
        multiarch="$(dpkg-architecture -qDEB_HOST_MULTIARCH 2>/dev/null || true)"
    fi
    for dir in ${LD_LIBRARY_PATH:+${LD_LIBRARY_PATH//:/ }} \
        ${multiarch:+/lib/$multiarch /usr/lib/$multiarch} \
        "/lib/$(uname -m)-linux-gnu" "/usr/lib/$(uname -m)-linux-gnu" \
        /lib64 /usr/lib64 /lib /usr/lib /usr/local/lib; do
        [[ -e "$dir/$name" ]] && return 0
    done
    return 1
}

check_system_libs() {
    local missing_pkgs=() have_x11=1 have_osmesa=1
    load_ldcache
    have_lib libX11.so.6 || have_x11=0
    have_lib libOSMesa.so.8 || have_osmesa=0
    [[ $have_x11 == 1 ]] || missing_pkgs+=(libx11-6)
    [[ $have_osmesa == 1 ]] || missing_pkgs+=(libosmesa6)
    if [[ ${#missing_pkgs[@]} -eq 0 ]]; then
        log "system libraries: libX11.so.6 and libOSMesa.so.8 present"
        return 0
    fi
    log "missing system packages: ${missing_pkgs[*]}"
    if is_root && command -v apt-get >/dev/null 2>&1; then
        apt_install "${missing_pkgs[@]}" || die "apt-get install ${missing_pkgs[*]} failed"
        load_ldcache
        have_x11=1
        have_osmesa=1
        have_lib libX11.so.6 || have_x11=0
        have_lib libOSMesa.so.8 || have_osmesa=0
    fi
    if [[ $have_x11 == 0 ]]; then
        die "libX11.so.6 is missing and Taichi cannot import without it; install it with: sudo apt-get install libx11-6 libosmesa6"
    fi
    if [[ $have_osmesa == 0 ]]; then
        printf '[bootstrap] WARNING: %s\n' \
            "libOSMesa.so.8 is missing: off-screen rendering will report itself unavailable; install it with: sudo apt-get install libx11-6 libosmesa6" >&2
    fi
}

# ------------------------------------------------------------------ 3. venv
venv_ok() {
    [[ -x "$VENV/bin/python" ]] && "$VENV/bin/python" -c 'import sys
sys.exit(0 if (3, 10) <= sys.version_info[:2] <= (3, 12) else 1)' >/dev/null 2>&1
}

create_venv() {
    # A partial venv from an earlier failure is cleared; refuse to clear a
    # directory that does not look like a venv.
    if [[ -e "$VENV" ]]; then
        if [[ -f "$VENV/pyvenv.cfg" || -z "$(ls -A "$VENV" 2>/dev/null)" ]]; then
            "$PY" -m venv --clear "$VENV"
        else
            die "$VENV exists, is not a working virtual environment and does not look like one (no pyvenv.cfg); remove it or set TAICHI_CBR_VENV"
        fi
    else
        "$PY" -m venv "$VENV"
    fi
}

ensure_venv() {
    if venv_ok; then
        log "venv: $VENV ($("$VENV/bin/python" -c 'import sys; print(sys.version.split()[0])'))"
        return 0
    fi
    if [[ -e "$VENV" ]]; then
        log "venv at $VENV is missing or broken; recreating with $PY (Python $PY_VER)"
    else
        log "creating venv at $VENV with $PY (Python $PY_VER)"
    fi
    mkdir -p "$(dirname "$VENV")"
    if ! create_venv; then
        # Debian/Ubuntu ship venv/ensurepip separately (python3-venv).
        if is_root && command -v apt-get >/dev/null 2>&1; then
            log "venv creation failed; installing python$PY_VER-venv"
            apt_install "python$PY_VER-venv" || apt_install python3-venv ||
                die "could not install python$PY_VER-venv / python3-venv"
            create_venv || die "venv creation with $PY failed even after installing python3-venv"
        else
            die "'$PY -m venv $VENV' failed; on Debian/Ubuntu install the venv module: sudo apt-get install python$PY_VER-venv (or python3-venv)"
        fi
    fi
    venv_ok || die "venv at $VENV does not work after creation"
    rm -f "$MARKER"
}

# --------------------------------------------------------------- 4. install
# The versions the README's figures were made with (on Python 3.11; see the file's header).
CONSTRAINTS="scripts/constraints.txt"

pyproject_hash() {
    # pyproject.toml and the constraints: a change of either reinstalls.
    if command -v sha256sum >/dev/null 2>&1; then
        cat pyproject.toml "$CONSTRAINTS" | sha256sum | cut -d' ' -f1
    else
        "$VENV/bin/python" -c 'import hashlib, sys
print(hashlib.sha256(open("pyproject.toml", "rb").read() + open(sys.argv[1], "rb").read()).hexdigest())' "$CONSTRAINTS"
    fi
}

package_installed() {
    # Installed as a distribution (not just importable from the checkout) and
    # the console script exists.
    [[ -x "$VENV/bin/taichi-cbr" ]] && "$VENV/bin/python" -c \
        'import importlib.metadata as m; m.distribution("taichi_cbr")' >/dev/null 2>&1
}

ensure_installed() {
    local want have=""
    want="$(pyproject_hash)"
    [[ -f "$MARKER" ]] && have="$(cat "$MARKER" 2>/dev/null || true)"
    if [[ "$have" == "$want" ]] && package_installed; then
        log "package: installed, pyproject.toml unchanged; skipping pip"
        return 0
    fi
    if [[ -n "$have" && "$have" != "$want" ]]; then
        log "pyproject.toml or $CONSTRAINTS changed since last install"
    fi
    if [[ "$PY_VER" != "3.11" ]]; then
        log "Python $PY_VER: the pinned versions of $CONSTRAINTS are for Python 3.11; pip takes the newest versions pyproject.toml allows, so curves differ from the README's figures"
    fi
    log "pip install -c $CONSTRAINTS -e \".[dev]\" (first time can take a few minutes)"
    rm -f "$MARKER"
    "$VENV/bin/python" -m pip install --disable-pip-version-check -q -c "$CONSTRAINTS" -e ".[dev]" ||
        die "pip install -c $CONSTRAINTS -e \".[dev]\" failed"
    package_installed || die "pip finished but taichi_cbr is not installed in $VENV"
    printf '%s\n' "$want" >"$MARKER"
}

# ---------------------------------------------------------- 5. environment
setup_env() {
    export TI_SKIP_VERSION_CHECK=ON
    export VTK_DEFAULT_OPENGL_WINDOW="${VTK_DEFAULT_OPENGL_WINDOW:-vtkOSOpenGLRenderWindow}"
    export TI_OFFLINE_CACHE_FILE_PATH="${TI_OFFLINE_CACHE_FILE_PATH:-${HOME:-/tmp}/.cache/taichi_cbr/ti_offline_cache}"
    export MPLBACKEND=Agg
    mkdir -p "$TI_OFFLINE_CACHE_FILE_PATH" 2>/dev/null || true
}

# -------------------------------------------------------------------- main
log "repository: $REPO_ROOT"
find_python
log "python: $PY (Python $PY_VER, $("$PY" -c 'import sys; print(sys.executable)'))"
check_system_libs
ensure_venv
ensure_installed
setup_env
log "set-up done in $((SECONDS - START_SECONDS)) s"

case "$JOB" in
    setup)
        exit 0
        ;;
    test)
        # one pytest worker per CPU core (pytest-xdist), each test file on one worker: the
        # files' module fixtures (formed specimens, diagnoses) are made once
        log "running: python -m pytest -q -n auto --dist loadfile $*"
        rc=0
        "$VENV/bin/python" -m pytest -q -n auto --dist loadfile "$@" || rc=$?
        if [[ $rc -eq 5 ]]; then
            printf '[bootstrap] ERROR: %s\n' "pytest collected no tests (exit 5); treating this as a failure" >&2
            exit 1
        fi
        exit "$rc"
        ;;
    demo)
        log "running: taichi-cbr run --specimen gradation-one --preset fast --seed 1 --out runs/demo $*"
        exec "$VENV/bin/taichi-cbr" run --specimen gradation-one --preset fast --seed 1 --out runs/demo "$@"
        ;;
esac

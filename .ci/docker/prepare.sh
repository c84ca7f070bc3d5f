#!/usr/bin/env bash
# Prepare a Debian 12 machine to build and run the clarke-framework container images, offline
# (no image registry is reachable here: the base image is made locally with debootstrap).
#
# Usage (as root):   .ci/docker/prepare.sh [--no-compose] [--no-wheels]
#
# Idempotent: every step is skipped when its result is already there, so a second run takes a
# few seconds (the project's own wheel is rebuilt every time so that an image never holds stale
# code). Steps, each printed with its duration:
#   1. apt:      install docker.io and debootstrap from Debian if missing
#   2. dockerd:  start `dockerd --bridge=none --iptables=false` in the background (no container
#                network is created; containers use --network host) unless `docker version` answers
#   3. base:     image clarke-base:bookworm from `debootstrap --variant=minbase
#                --include=python3,python3-venv,python3-pip bookworm`, unless the image exists;
#                the root file system tarball is cached in $CLARKE_CI_CACHE to skip debootstrap
#   4. compose:  Docker Compose v2 as a CLI plugin, built with Go from the Go module proxy, if
#                `docker compose version` fails
#   5. wheels:   wheels of the project and all its dependencies, built on the host with a
#                Python 3.11 (the base image's python3 is 3.11), into $CLARKE_WHEEL_DIR: what
#                docker/Dockerfile installs (no optional extra unless CLARKE_WHEEL_EXTRAS says).
#                The shared objects in them are stripped (strip --strip-unneeded, binutils, the
#                wheel's RECORD updated): their symbol tables and debug info were about 30 MB
#                of the image, and the image build has no network to get binutils itself. Not
#                those of a wheel with grafted libraries (a <name>.libs/ folder, e.g. numpy):
#                auditwheel's patchelf edits do not survive strip (the loader refuses them)
#
# Environment (all optional):
#   CLARKE_CI_CACHE      cache folder (default /var/cache/clarke-ci): rootfs tarball, dockerd log
#   CLARKE_WHEEL_DIR     wheel folder (default <project>/build/wheels; docker/Dockerfile copies
#                        build/wheels, so change it only for other uses)
#   CLARKE_WHEEL_PYTHON  the Python 3.11 that builds the wheels (default: the first 3.11 with pip
#                        of /usr/bin/python3.11, python3.11, python3)
#   CLARKE_WHEEL_EXTRAS  optional extras to include, e.g. figures (for an image built with
#                        --build-arg EXTRAS=figures; default none: the lean service image)
#   CLARKE_BASE_IMAGE    base image name (default clarke-base:bookworm)
#   CLARKE_DEBIAN_MIRROR debootstrap mirror (default http://deb.debian.org/debian)
#   CLARKE_DOCKERD_LOG   dockerd log file (default $CLARKE_CI_CACHE/dockerd.log)
#   CLARKE_DOCKERD_TIMEOUT  seconds to wait for dockerd to answer (default 60)
#   CLARKE_GOPATH        GOPATH of the compose build (default /tmp/gopath)
#   COMPOSE_VERSION      Docker Compose version to build (default v2.29.7)
set -euo pipefail
export LC_ALL=C
export DEBIAN_FRONTEND=noninteractive

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
CACHE="${CLARKE_CI_CACHE:-/var/cache/clarke-ci}"
WHEEL_DIR="${CLARKE_WHEEL_DIR:-$ROOT/build/wheels}"
WHEEL_EXTRAS="${CLARKE_WHEEL_EXTRAS:-}"
BASE_IMAGE="${CLARKE_BASE_IMAGE:-clarke-base:bookworm}"
MIRROR="${CLARKE_DEBIAN_MIRROR:-http://deb.debian.org/debian}"
DOCKERD_LOG="${CLARKE_DOCKERD_LOG:-$CACHE/dockerd.log}"
DOCKERD_TIMEOUT="${CLARKE_DOCKERD_TIMEOUT:-60}"
GOPATH_DIR="${CLARKE_GOPATH:-/tmp/gopath}"
COMPOSE_VERSION="${COMPOSE_VERSION:-v2.29.7}"
SUITE=bookworm
INCLUDE=python3,python3-venv,python3-pip
ROOTFS_TAR="$CACHE/rootfs-$SUITE-minbase-$(echo "$INCLUDE" | tr ',' '+').tar"
PLUGIN=/usr/local/lib/docker/cli-plugins/docker-compose

DO_COMPOSE=1
DO_WHEELS=1
for arg in "$@"; do
    case "$arg" in
        --no-compose) DO_COMPOSE=0 ;;
        --no-wheels) DO_WHEELS=0 ;;
        -h|--help) sed -n '2,/^set -euo/p' "$0" | sed '$d; s/^# \{0,1\}//'; exit 0 ;;
        *) echo "prepare.sh: unknown argument $arg (see --help)" >&2; exit 2 ;;
    esac
done

[ "$(id -u)" -eq 0 ] || { echo "prepare.sh: run as root (it installs packages and starts dockerd)" >&2; exit 1; }
mkdir -p "$CACHE"

# One prepare at a time on a machine (two sessions, or CI and a developer, may race).
exec 9>"$CACHE/prepare.lock"
if ! flock -n 9; then
    echo "[prepare] another prepare.sh holds $CACHE/prepare.lock; waiting (at most 30 min)"
    flock -w 1800 9 || { echo "prepare.sh: $CACHE/prepare.lock still held after 30 min" >&2; exit 1; }
fi

# ---- timing --------------------------------------------------------------------------------
T_ALL=$EPOCHREALTIME
SUMMARY=()
since() { awk -v a="$1" -v b="$EPOCHREALTIME" 'BEGIN { printf "%.1f", b - a }'; }
begin() { STEP="$1"; T_STEP=$EPOCHREALTIME; echo "[prepare] $STEP: $2"; }
end() {   # end <what happened>
    local d; d="$(since "$T_STEP")"
    printf '[prepare] %s: %s (%s s)\n' "$STEP" "$1" "$d"
    SUMMARY+=("$(printf '  %-22s %7s s  %s' "$STEP" "$d" "$1")")
}
# A sub-step measured on its own inside a step (debootstrap, import, ...).
timed() {  # timed <label> <command...>: its exit status is the command's
    local label="$1" t0=$EPOCHREALTIME d rc=0; shift
    "$@" || rc=$?
    d="$(since "$t0")"
    printf '[prepare]   %s took %s s%s\n' "$label" "$d" "$([ "$rc" = 0 ] || echo " and FAILED (exit $rc)")"
    [ "$rc" = 0 ] && SUMMARY+=("$(printf '    %-20s %7s s' "$label" "$d")")
    return "$rc"
}
quiet() { "$@" >/dev/null; }
to_log() { local log="$1"; shift; "$@" >"$log" 2>&1; }

TMP_DIRS=()
cleanup() { local d; for d in "${TMP_DIRS[@]}"; do rm -rf "$d"; done; }
trap cleanup EXIT

# ---- 1. packages ---------------------------------------------------------------------------
begin apt "docker.io and debootstrap"
missing=()
command -v dockerd >/dev/null 2>&1 || missing+=(docker.io)
command -v debootstrap >/dev/null 2>&1 || missing+=(debootstrap)
command -v docker >/dev/null 2>&1 || [[ " ${missing[*]} " == *" docker.io "* ]] || missing+=(docker.io)
if [ ${#missing[@]} -gt 0 ]; then
    # Keep the package scripts from starting dockerd with its default bridge network and
    # iptables rules: we start it ourselves below, without them.
    POLICY=/usr/sbin/policy-rc.d
    own_policy=0
    if [ ! -e "$POLICY" ]; then
        printf '#!/bin/sh\nexit 101\n' >"$POLICY"; chmod 755 "$POLICY"; own_policy=1
    fi
    timed "apt-get update" apt-get update -qq
    timed "apt-get install" quiet apt-get install -y -qq --no-install-recommends "${missing[@]}"
    [ "$own_policy" = 1 ] && rm -f "$POLICY"
    end "installed ${missing[*]}"
else
    end "already installed"
fi

# ---- 2. docker engine ----------------------------------------------------------------------
begin dockerd "engine answering"
docker_up() { timeout 10 docker version >/dev/null 2>&1; }
if docker_up; then
    end "already running"
else
    pid=""
    [ -s /var/run/docker.pid ] && pid="$(cat /var/run/docker.pid)"
    if [ -n "$pid" ] && kill -0 "$pid" 2>/dev/null; then
        echo "[prepare]   dockerd (pid $pid) is starting; waiting for it"
    else
        mkdir -p "$(dirname "$DOCKERD_LOG")"
        echo "[prepare]   starting dockerd --bridge=none --iptables=false (log: $DOCKERD_LOG)"
        # 9>&-: the daemon must not inherit (and so hold forever) the lock of this script.
        setsid nohup dockerd --bridge=none --iptables=false >>"$DOCKERD_LOG" 2>&1 </dev/null 9>&- &
    fi
    deadline=$((SECONDS + DOCKERD_TIMEOUT))
    until docker_up; do
        if [ "$SECONDS" -ge "$deadline" ]; then
            echo "prepare.sh: dockerd did not answer within ${DOCKERD_TIMEOUT} s; last lines of $DOCKERD_LOG:" >&2
            tail -n 30 "$DOCKERD_LOG" >&2 || true
            exit 1
        fi
        sleep 0.5
    done
    end "started"
fi

# ---- 3. base image -------------------------------------------------------------------------
begin base "$BASE_IMAGE"
if docker image inspect "$BASE_IMAGE" >/dev/null 2>&1; then
    end "image exists"
else
    how="imported from cached $ROOTFS_TAR"
    if [ ! -s "$ROOTFS_TAR" ]; then
        ROOTFS="$(mktemp -d /tmp/clarke-rootfs.XXXXXX)"; TMP_DIRS+=("$ROOTFS")
        timed debootstrap to_log "$CACHE/debootstrap.log" \
            debootstrap --variant=minbase --include="$INCLUDE" "$SUITE" "$ROOTFS" "$MIRROR" || {
                echo "prepare.sh: debootstrap failed; last lines of $CACHE/debootstrap.log:" >&2
                tail -n 30 "$CACHE/debootstrap.log" >&2; exit 1; }
        # Nothing of the bootstrap's downloads is needed in an image.
        rm -rf "$ROOTFS"/var/cache/apt/archives/*.deb "$ROOTFS"/var/lib/apt/lists/* "$ROOTFS"/debootstrap
        timed "rootfs tarball" tar -C "$ROOTFS" -cf "$ROOTFS_TAR.tmp" .
        mv "$ROOTFS_TAR.tmp" "$ROOTFS_TAR"
        how="debootstrapped and imported (tarball cached in $ROOTFS_TAR)"
    fi
    # docker import keeps no environment: give the base what a Debian image has.
    timed "docker import" quiet docker import \
        --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
        --change 'ENV LANG=C.UTF-8' \
        --change 'CMD ["/bin/bash"]' \
        "$ROOTFS_TAR" "$BASE_IMAGE"
    end "$how"
fi

# ---- 4. docker compose v2 ------------------------------------------------------------------
begin compose "docker compose (v2 CLI plugin)"
if [ "$DO_COMPOSE" = 0 ]; then
    end "skipped (--no-compose)"
elif docker compose version >/dev/null 2>&1; then
    end "present: $(docker compose version --short 2>/dev/null || docker compose version)"
else
    command -v go >/dev/null 2>&1 || PATH="$PATH:/usr/local/go/bin"
    if ! command -v go >/dev/null 2>&1; then
        echo "prepare.sh: no Go toolchain found (Debian's golang-go 1.19 is too old for compose $COMPOSE_VERSION);" \
             "install Go >= 1.21 or pass --no-compose" >&2
        exit 1
    fi
    # The module proxy serves github.com/docker/compose/v2; the main package is ./cmd.
    echo "[prepare]   go install github.com/docker/compose/v2/cmd@$COMPOSE_VERSION (about 3 min; log: $CACHE/compose-build.log)"
    timed "compose build" to_log "$CACHE/compose-build.log" \
        env GOPATH="$GOPATH_DIR" GOFLAGS="-mod=mod -buildvcs=false" GOTOOLCHAIN=local \
        go install -trimpath \
        -ldflags "-s -w -X github.com/docker/compose/v2/internal.Version=$COMPOSE_VERSION" \
        "github.com/docker/compose/v2/cmd@$COMPOSE_VERSION" || {
            echo "prepare.sh: building compose failed; last lines of $CACHE/compose-build.log:" >&2
            tail -n 30 "$CACHE/compose-build.log" >&2; exit 1; }
    install -D -m 0755 "$GOPATH_DIR/bin/cmd" "$PLUGIN"
    end "built $COMPOSE_VERSION into $PLUGIN: $(docker compose version --short)"
fi

# ---- 5. wheels -----------------------------------------------------------------------------
begin wheels "$WHEEL_DIR"
if [ "$DO_WHEELS" = 0 ]; then
    end "skipped (--no-wheels)"
else
    py311_with_pip() { "$1" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' 2>/dev/null &&
                       "$1" -m pip --version >/dev/null 2>&1; }
    PY=""
    for c in ${CLARKE_WHEEL_PYTHON:-} /usr/bin/python3.11 python3.11 python3; do
        if command -v "$c" >/dev/null 2>&1 && py311_with_pip "$c"; then PY="$c"; break; fi
    done
    if [ -z "$PY" ] && [ -z "${CLARKE_WHEEL_PYTHON:-}" ] && [ -x /usr/bin/python3 ]; then
        timed "apt-get install python3-pip" quiet apt-get install -y -qq --no-install-recommends python3-pip
        py311_with_pip /usr/bin/python3 && PY=/usr/bin/python3
    fi
    [ -n "$PY" ] || { echo "prepare.sh: no Python 3.11 with pip found (set CLARKE_WHEEL_PYTHON)" >&2; exit 1; }

    # Build from a clean copy of the tree: setuptools builds in the source folder and would
    # otherwise leave build/lib behind (and pick stale modules up from it next time).
    SRC="$(mktemp -d /tmp/clarke-wheel-src.XXXXXX)"; TMP_DIRS+=("$SRC")
    tar -C "$ROOT" --exclude=./.git --exclude=./.venv --exclude=./build --exclude=./out \
        --exclude='*.egg-info' --exclude=__pycache__ --exclude=./.pytest_cache --exclude=./.hypothesis \
        -cf - . | tar -C "$SRC" -xf -

    # Dependencies are rebuilt when pyproject.toml (their list), the extras or the Python change.
    key="$(cat "$ROOT/pyproject.toml" <("$PY" -c 'import sys; print(sys.version)'; echo "extras=$WHEEL_EXTRAS") |
           sha256sum | cut -c1-16)"
    STAMP="$WHEEL_DIR/.complete-$key"
    WANT="clarke-framework${WHEEL_EXTRAS:+[$WHEEL_EXTRAS]}"   # what the image installs
    SRC_WANT="$SRC${WHEEL_EXTRAS:+[$WHEEL_EXTRAS]}"
    complete() {  # every requirement of $WANT resolves from the wheel folder alone
        PIP_BREAK_SYSTEM_PACKAGES=1 "$PY" -m pip install --dry-run --ignore-installed --quiet \
            --no-index --find-links "$WHEEL_DIR" "$WANT" >/dev/null 2>&1
    }
    mkdir -p "$WHEEL_DIR"
    rm -f "$WHEEL_DIR"/clarke_framework-*.whl
    if [ -f "$STAMP" ]; then
        timed "project wheel" "$PY" -m pip wheel --quiet --no-deps --wheel-dir "$WHEEL_DIR" "$SRC"
        how="dependencies up to date; project wheel rebuilt"
    else
        find "$WHEEL_DIR" -mindepth 1 -delete
        timed "all wheels" "$PY" -m pip wheel --quiet --wheel-dir "$WHEEL_DIR" "$SRC_WANT"
        how="built all with $PY ($("$PY" --version 2>&1))"
        STRIP=1
    fi
    if ! complete; then
        echo "[prepare]   wheel folder incomplete; rebuilding all wheels"
        find "$WHEEL_DIR" -mindepth 1 -delete
        timed "all wheels" "$PY" -m pip wheel --quiet --wheel-dir "$WHEEL_DIR" "$SRC_WANT"
        complete || { echo "prepare.sh: $WANT does not resolve from $WHEEL_DIR" >&2; exit 1; }
        how="rebuilt all with $PY"
        STRIP=1
    fi
    if [ "${STRIP:-0}" = 1 ]; then
        command -v strip >/dev/null 2>&1 ||
            timed "apt-get install binutils" quiet apt-get install -y -qq --no-install-recommends binutils
        timed "strip shared objects" "$PY" - "$WHEEL_DIR" <<'PYEOF'
import base64, hashlib, os, subprocess, sys, tempfile, zipfile
from pathlib import Path

def digest(data: bytes) -> str:
    return "sha256=" + base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()

before = after = 0
for whl in sorted(Path(sys.argv[1]).glob("*.whl")):
    with zipfile.ZipFile(whl) as z:
        infos = z.infolist()
        data = {i.filename: z.read(i) for i in infos}
    if any(n.split("/", 1)[0].endswith(".libs") for n in data):
        continue   # auditwheel grafted libraries and patchelf-edited the objects: leave them
    sos = [n for n in data if n.endswith(".so") or ".so." in n.rsplit("/", 1)[-1]]
    if not sos:
        continue
    with tempfile.TemporaryDirectory() as tmp:
        for n in sos:
            f = Path(tmp, n.replace("/", "__"))
            f.write_bytes(data[n])
            subprocess.run(["strip", "--strip-unneeded", str(f)], check=True)
            before, after = before + len(data[n]), after + f.stat().st_size
            data[n] = f.read_bytes()
    record = next(n for n in data if n.endswith(".dist-info/RECORD"))
    lines = []
    for line in data[record].decode().splitlines():
        path = line.rsplit(",", 2)[0]
        lines.append(f"{path},{digest(data[path])},{len(data[path])}" if path in sos else line)
    data[record] = ("\n".join(lines) + "\n").encode()
    tmp_whl = whl.with_suffix(".tmp")
    with zipfile.ZipFile(tmp_whl, "w", zipfile.ZIP_DEFLATED) as z:
        for i in infos:
            z.writestr(i, data[i.filename], compress_type=zipfile.ZIP_DEFLATED)
    os.replace(tmp_whl, whl)
print(f"[prepare]   shared objects: {before / 1e6:.1f} MB -> {after / 1e6:.1f} MB")
PYEOF
        complete || { echo "prepare.sh: $WANT does not resolve from $WHEEL_DIR after stripping" >&2; exit 1; }
        how="$how; shared objects stripped"
    fi
    touch "$STAMP"
    end "$how; $(find "$WHEEL_DIR" -name '*.whl' | wc -l) wheels for $WANT, $(du -sh "$WHEEL_DIR" | cut -f1)"
fi

echo "[prepare] done in $(since "$T_ALL") s:"
printf '%s\n' "${SUMMARY[@]}"

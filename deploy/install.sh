#!/usr/bin/env bash
# Install (or uninstall) TU-3 Follow on a Raspberry Pi: service user, venv under /opt, the wheel,
# a default config that is never overwritten, udev rules, the systemd unit; then enable the service.
#
#   sudo deploy/install.sh [--wheel FILE] [--wheelhouse DIR] [--lock FILE] [--python PY] [--now]
#   sudo deploy/install.sh --uninstall [--purge]
#   deploy/install.sh --root /tmp/stage ...        # or DESTDIR=/tmp/stage: stage into a tree, touch nothing else
#
# Dependencies come from the lock, requirements/runtime-<machine>.txt (the Pi: runtime-aarch64.txt),
# hashed. Idempotent: running it twice gives the same tree; an existing /etc/tu3-follow/config.toml is kept.
# With --root/DESTDIR nothing outside that directory is changed: no user is created (the sysusers.d
# file is installed so systemd-sysusers creates it on first boot), no udev reload, no daemon-reload;
# the service is enabled with `systemctl --root` (a symlink in the tree) and the venv's scripts are
# rewritten to their final /opt/tu3-follow path.
set -euo pipefail

NAME=tu3-follow
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
SRC="$(dirname "$HERE")"

ROOT="${DESTDIR:-}"
WHEEL=""
WHEELHOUSE=""
LOCK=""
PYTHON="${PYTHON:-python3}"
UNINSTALL=0
PURGE=0
START_NOW=0
NO_DEPS=0
SYSTEMD_VERSION=""

usage() { sed -n '2,14p' "$0" | sed 's/^# \{0,1\}//'; }
die() { echo "install.sh: $*" >&2; exit 1; }
say() { echo "install.sh: $*"; }

while [ $# -gt 0 ]; do
    case "$1" in
        --root) ROOT="${2:?--root needs a directory}"; shift 2 ;;
        --root=*) ROOT="${1#*=}"; shift ;;
        --wheel) WHEEL="${2:?--wheel needs a file}"; shift 2 ;;
        --wheelhouse) WHEELHOUSE="${2:?--wheelhouse needs a directory}"; shift 2 ;;
        --lock) LOCK="${2:?--lock needs a file}"; shift 2 ;;
        --python) PYTHON="${2:?--python needs an interpreter}"; shift 2 ;;
        --no-deps) NO_DEPS=1; shift ;;  # install only the wheel (tests; dependencies already present)
        --systemd-version) SYSTEMD_VERSION="${2:?}"; shift 2 ;;  # for staging for another systemd
        --now) START_NOW=1; shift ;;
        --uninstall) UNINSTALL=1; shift ;;
        --purge) PURGE=1; shift ;;
        -h|--help) usage; exit 0 ;;
        *) die "unknown option $1 (see --help)" ;;
    esac
done

ROOT="${ROOT%/}"            # "" means the live system
LIVE=0; [ -z "$ROOT" ] && LIVE=1
OPT="$ROOT/opt/$NAME"
VENV="$OPT/venv"
ETC="$ROOT/etc/$NAME"
UNIT_DIR="$ROOT/etc/systemd/system"
UNIT="$UNIT_DIR/$NAME.service"
DROPIN="$UNIT_DIR/$NAME.service.d/10-restart-backoff.conf"
UDEV="$ROOT/etc/udev/rules.d/99-$NAME.rules"
SYSUSERS="$ROOT/usr/lib/sysusers.d/$NAME.conf"

if [ "$LIVE" = 1 ] && [ "$(id -u)" != 0 ]; then
    die "installing on the live system needs root (sudo), or stage with --root DIR"
fi
if [ -z "$SYSTEMD_VERSION" ]; then
    SYSTEMD_VERSION="$(systemctl --version 2>/dev/null | awk 'NR==1 {print $2}' | tr -dc '0-9')"
    SYSTEMD_VERSION="${SYSTEMD_VERSION:-0}"
fi

systemctl_() { if [ "$LIVE" = 1 ]; then systemctl "$@"; else systemctl --root="$ROOT" "$@"; fi; }

# ------------------------------------------------------------------------------------ uninstall
if [ "$UNINSTALL" = 1 ]; then
    if [ "$LIVE" = 1 ]; then
        systemctl stop "$NAME.service" 2>/dev/null || true
    fi
    if [ -f "$UNIT" ]; then
        systemctl_ disable "$NAME.service" >/dev/null 2>&1 || true
    fi
    rm -f "$UNIT" "$DROPIN" "$UDEV"
    rmdir "$UNIT_DIR/$NAME.service.d" 2>/dev/null || true
    rm -rf "$OPT"
    if [ "$LIVE" = 1 ]; then
        systemctl daemon-reload || true
        udevadm control --reload 2>/dev/null || true
    fi
    if [ "$PURGE" = 1 ]; then
        rm -rf "$ETC" "$ROOT/var/lib/$NAME" "$ROOT/var/log/$NAME"
        rm -f "$SYSUSERS"
        if [ "$LIVE" = 1 ] && id "$NAME" >/dev/null 2>&1; then
            userdel "$NAME" || say "could not remove user $NAME"
        fi
        say "removed $NAME with its config, flight records and user"
    else
        say "removed $NAME; kept $ETC (config), /var/lib/$NAME (flights) and the user (--purge removes them)"
    fi
    exit 0
fi

# -------------------------------------------------------------------------------------- install
[ -f "$HERE/$NAME.service" ] || die "$HERE/$NAME.service missing: run from a source checkout"
command -v "$PYTHON" >/dev/null || die "no $PYTHON (Raspberry Pi OS: sudo apt install python3-venv)"
"$PYTHON" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else 1)' \
    || die "$PYTHON is $("$PYTHON" -V 2>&1); TU-3 Follow needs Python >= 3.11"

[ -z "$WHEEL" ] || [ -f "$WHEEL" ] || die "no wheel at $WHEEL"
if [ "$NO_DEPS" = 0 ]; then  # the lock for this machine, checked before anything is changed
    if [ -z "$LOCK" ]; then
        LOCK="$SRC/requirements/runtime-$("$PYTHON" -c 'import platform; print(platform.machine())').txt"
    fi
    [ -f "$LOCK" ] || die "no lock at $LOCK for this machine (make lock writes requirements/runtime-<machine>.txt)"
    "$PYTHON" -c 'import sys; sys.exit(0 if sys.version_info[:2] == (3, 11) else 1)' \
        || die "the locks are for Python 3.11 (Raspberry Pi OS bookworm); $PYTHON is $("$PYTHON" -V 2>&1)"
fi

# 1. The service user: sysusers.d describes it; on the live system create it now.
install -D -m 0644 "$HERE/$NAME.sysusers" "$SYSUSERS"
if [ "$LIVE" = 1 ]; then
    if command -v systemd-sysusers >/dev/null; then
        systemd-sysusers "$SYSUSERS"
    elif ! id "$NAME" >/dev/null 2>&1; then
        useradd --system --home-dir "/var/lib/$NAME" --no-create-home --shell /usr/sbin/nologin \
            --groups video,dialout "$NAME"
    fi
fi

# 2. The venv under /opt (kept between runs) and the wheel: given, or built from this checkout
#    (the build fetches setuptools from PyPI unless --wheel is given).
install -d -m 0755 "$OPT"
if [ ! -x "$VENV/bin/python" ]; then
    say "creating $VENV/"
    "$PYTHON" -m venv "$VENV"
fi
if [ -z "$WHEEL" ]; then
    BUILD="$(mktemp -d)"
    trap 'rm -rf "$BUILD"' EXIT
    say "building the wheel from $SRC"
    "$VENV/bin/python" -m pip wheel --quiet --disable-pip-version-check --no-deps -w "$BUILD" "$SRC" \
        || die "building the wheel failed (pip wheel $SRC); pass one with --wheel FILE"
    WHEEL="$(ls "$BUILD"/tu3_follow-*.whl)"
fi
[ -f "$WHEEL" ] || die "no wheel at $WHEEL"
PIP_ARGS=(--quiet --disable-pip-version-check --no-input)
[ -n "$WHEELHOUSE" ] && PIP_ARGS+=(--no-index --find-links "$WHEELHOUSE")
if [ "$NO_DEPS" = 0 ]; then
    # Dependencies: exactly the lock's files (hashed binary wheels; the Pi's are checked by
    # tests/test_wheels_aarch64.py and deploy/emulate-pi.sh), never a resolve of the day ...
    say "installing the dependencies from $LOCK"
    "$VENV/bin/python" -m pip install "${PIP_ARGS[@]}" --require-hashes --only-binary=:all: -r "$LOCK" \
        || die "pip could not install the locked dependencies from $LOCK"
fi
# ... then always our wheel itself, so a rebuilt checkout with the same version number replaces the old code.
"$VENV/bin/python" -m pip install "${PIP_ARGS[@]}" --no-deps --force-reinstall "$WHEEL" \
    || die "pip could not install $WHEEL into $VENV"
if [ "$LIVE" = 0 ]; then
    # Staged: point the venv's scripts at the path they will have on the target (symlinks untouched).
    grep -rlF --null "$VENV" "$VENV/bin" "$VENV/pyvenv.cfg" 2>/dev/null \
        | xargs -0 -r sed -i "s#$VENV#/opt/$NAME/venv#g"
fi
install -m 0644 "$HERE/README.md" "$OPT/README.md"

# 3. Config: a commented default, never over an existing file.
install -d -m 0750 "$ETC"
if [ -e "$ETC/config.toml" ]; then
    say "keeping the existing $ETC/config.toml"
else
    install -m 0640 "$HERE/config.toml" "$ETC/config.toml"
    say "installed the default config $ETC/config.toml: check camera and link before the first flight"
fi
# Every key with its default, from the installed package itself (so it always matches the code).
"$VENV/bin/python" -c 'import importlib.resources as r, sys
sys.stdout.write(r.files("app").joinpath("default_config.toml").read_text())' > "$ETC/config.toml.default.tmp" \
    || die "cannot read app/default_config.toml from the installed package"
mv -f "$ETC/config.toml.default.tmp" "$ETC/config.toml.default"
chmod 0644 "$ETC/config.toml.default"
if [ "$LIVE" = 1 ]; then
    chgrp "$NAME" "$ETC" "$ETC/config.toml"
fi

# 4. udev rules: /dev/tu3-camera, /dev/tu3-fc, /dev/tu3-fc-usb.
install -D -m 0644 "$HERE/99-$NAME.rules" "$UDEV"
if [ "$LIVE" = 1 ]; then
    udevadm control --reload
    udevadm trigger --subsystem-match=video4linux --subsystem-match=tty || true
fi

# 5. The unit (and the back-off drop-in where systemd knows its keys), enabled.
install -D -m 0644 "$HERE/$NAME.service" "$UNIT"
if [ "$SYSTEMD_VERSION" -ge 254 ]; then
    install -D -m 0644 "$HERE/10-restart-backoff.conf" "$DROPIN"
else
    rm -f "$DROPIN"; rmdir "$UNIT_DIR/$NAME.service.d" 2>/dev/null || true
fi
[ "$LIVE" = 1 ] && systemctl daemon-reload
systemctl_ enable "$NAME.service" >/dev/null 2>&1 || die "systemctl enable $NAME.service failed"
if [ "$START_NOW" = 1 ] && [ "$LIVE" = 1 ]; then
    systemctl restart "$NAME.service"
fi
if [ "$START_NOW" = 1 ] || [ "$LIVE" = 0 ]; then
    say "installed $NAME into ${ROOT:-/}; the service is enabled"
else
    say "installed $NAME; the service is enabled and starts at boot (now: systemctl start $NAME)"
fi

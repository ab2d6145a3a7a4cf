#!/usr/bin/env bash
# deploy/emulate-pi.sh: run TU-3 Follow on the Raspberry Pi's CPUs without a Pi.
#
# Builds (once) a Debian bookworm arm64 root (Raspberry Pi OS's base) with debootstrap, installs the
# runtime into it from the Pi's lock (requirements/runtime-aarch64.txt, hashed aarch64 wheels, as
# deploy/install.sh does on a Pi) and copies this checkout in, then runs under qemu-user with
# QEMU_CPU=cortex-a72 (Pi 4) and cortex-a76 (Pi 5):
#   - `tu3-follow eval` with bobby2 (fp32) and bobby2-int8 on a few ../shared clips, each model's AO
#     compared with the SAME model's AO on this x86 machine (fp32 with fp32, int8 with int8; must agree
#     within 0.01),
#   - `tu3-follow sim --scenario pilot-mode` (must pass),
#   - `tu3-follow doctor` (config, camera = a shared clip, model + self-check, zenoh; no autopilot).
# Exit 0 when all of it held. Root only (chroot, mounts, binfmt_misc). Timings under emulation mean
# nothing for a Pi (see deploy/README.md, "The Pi's CPUs, emulated").
#
#   sudo deploy/emulate-pi.sh                        # everything (first run ~10 min to build the root)
#   CLIPS=car16_2 MAX_FRAMES=60 deploy/emulate-pi.sh # a shorter check
#
# Environment: TU3_PI_ROOT (default /var/tmp/tu3-pi/root), TU3_SHARED (default <checkout>/../shared),
# HOST_PYTHON (default <checkout>/.venv/bin/python), CLIPS (default car16_2,person12_1), MAX_FRAMES
# (frames per clip, default 150), CPUS (default "cortex-a72 cortex-a76"), OUT (default /tmp/tu3-emulate-pi).
set -euo pipefail

REPO=$(cd "$(dirname "$0")/.." && pwd)
ROOT=${TU3_PI_ROOT:-/var/tmp/tu3-pi/root}
SHARED=${TU3_SHARED:-$REPO/../shared}
HOST_PYTHON=${HOST_PYTHON:-$REPO/.venv/bin/python}
CLIPS=${CLIPS:-car16_2,person12_1}
MAX_FRAMES=${MAX_FRAMES:-150}
CPUS=${CPUS:-cortex-a72 cortex-a76}
OUT=${OUT:-/tmp/tu3-emulate-pi}
MIRROR=${MIRROR:-http://deb.debian.org/debian}
SRC=/opt/tu3/src      # the checkout inside the root
VENV=/opt/tu3/venv    # the runtime inside the root

say() { printf '== %s\n' "$*"; }
die() { printf 'emulate-pi: %s\n' "$*" >&2; exit 2; }

[ "$(id -u)" = 0 ] || die "needs root (chroot, mount, binfmt_misc): sudo $0"
for tool in qemu-aarch64-static debootstrap chroot; do
  command -v "$tool" >/dev/null || die "$tool missing: apt-get install -y qemu-user-static debootstrap"
done
[ -d "$SHARED/data/sot" ] || die "no clips at $SHARED/data/sot (set TU3_SHARED)"
[ -x "$HOST_PYTHON" ] || die "no host python at $HOST_PYTHON (set HOST_PYTHON to the project's venv python)"
mkdir -p "$OUT"

# --- binfmt_misc: the kernel runs aarch64 binaries through qemu (no update-binfmts on these machines)
if [ ! -e /proc/sys/fs/binfmt_misc/register ]; then
  mount -t binfmt_misc binfmt_misc /proc/sys/fs/binfmt_misc || die "cannot mount binfmt_misc"
fi
if [ ! -e /proc/sys/fs/binfmt_misc/qemu-aarch64 ]; then
  # qemu-user-static's own line (magic, mask, interpreter; flags F: the interpreter is opened now, so
  # the root needs no copy of it)
  grep -v '^#' /usr/lib/binfmt.d/qemu-aarch64.conf > /proc/sys/fs/binfmt_misc/register
fi

# --- the arm64 root (once; ~4 min)
if [ ! -f "$ROOT/.tu3-debootstrap-done" ]; then
  say "debootstrap bookworm arm64 into $ROOT (a few minutes)"
  rm -rf "$ROOT"
  mkdir -p "$ROOT"
  nice -n 10 debootstrap --arch=arm64 --variant=minbase \
    --include=python3,python3-venv,python3-pip,ca-certificates bookworm "$ROOT" "$MIRROR"
  touch "$ROOT/.tu3-debootstrap-done"
fi
cp /etc/resolv.conf "$ROOT/etc/resolv.conf"
cp /etc/ssl/certs/ca-certificates.crt "$ROOT/etc/ssl/certs/ca-certificates.crt"
printf '[global]\ncert = /etc/ssl/certs/ca-certificates.crt\n' > "$ROOT/etc/pip.conf"

# --- mounts, undone on exit
MOUNTS=()
cleanup() {
  local i
  for ((i = ${#MOUNTS[@]} - 1; i >= 0; i--)); do umount -l "${MOUNTS[$i]}" 2>/dev/null || true; done
}
trap cleanup EXIT
bind() {  # bind SRC DST [ro]
  mkdir -p "$2"
  mount --bind "$1" "$2"
  MOUNTS+=("$2")
  if [ "${3:-}" = ro ]; then mount -o remount,bind,ro "$2"; fi
}
mkdir -p "$ROOT/proc" "$ROOT/sys"
mount -t proc proc "$ROOT/proc"; MOUNTS+=("$ROOT/proc")
mount -t sysfs sysfs "$ROOT/sys"; MOUNTS+=("$ROOT/sys")
bind /dev "$ROOT/dev"
bind "$(cd "$SHARED" && pwd)" "$ROOT/work/shared" ro

in_root() {  # in_root QEMU_CPU COMMAND...: run COMMAND in the root, in the checkout, on that CPU
  local cpu=$1; shift
  chroot "$ROOT" /usr/bin/env -i QEMU_CPU="$cpu" HOME=/root PATH=/usr/local/bin:/usr/bin:/bin \
    LANG=C.UTF-8 TU3_SHARED=/work/shared /bin/sh -c "cd $SRC && $*"
}

# --- fake /proc/cpuinfo: the guest would see the host's x86 one, and onnxruntime's aarch64 CPU
# detection crashes on it under qemu 7.2
cpuinfo() {  # cpuinfo PART VARIANT FEATURES
  local n i
  n=$(ls -d /sys/devices/system/cpu/cpu[0-9]* | wc -l)
  for ((i = 0; i < n; i++)); do
    printf 'processor\t: %d\nBogoMIPS\t: 108.00\nFeatures\t: %s\nCPU implementer\t: 0x41\n' "$i" "$3"
    printf 'CPU architecture: 8\nCPU variant\t: %s\nCPU part\t: %s\nCPU revision\t: 1\n\n' "$2" "$1"
  done
}
cpuinfo 0xd08 0x0 "fp asimd evtstrm crc32 cpuid" > "$OUT/cpuinfo-cortex-a72"
cpuinfo 0xd0b 0x4 "fp asimd evtstrm aes pmull sha1 sha2 crc32 atomics fphp asimdhp cpuid asimdrdm lrcpc dcpop asimddp" \
  > "$OUT/cpuinfo-cortex-a76"

# --- the checkout (tracked and new files, not .git/.venv) and the runtime from aarch64 wheels
say "copy $REPO into $ROOT$SRC"
rm -rf "$ROOT$SRC"
mkdir -p "$ROOT$SRC"
(cd "$REPO" && git ls-files -z --cached --others --exclude-standard | tar --null -T - -cf -) | tar -C "$ROOT$SRC" -xf -
LOCK=requirements/runtime-aarch64.txt
[ -f "$REPO/$LOCK" ] || die "no $LOCK in $REPO (make lock writes it)"
STAMP=$(sha256sum "$REPO/$LOCK" | cut -c1-16)
if [ "$(cat "$ROOT/opt/tu3/.venv-stamp" 2>/dev/null)" != "$STAMP" ]; then
  say "pip install the runtime from $LOCK (hashed aarch64 wheels, a few minutes)"
  mount --bind "$OUT/cpuinfo-cortex-a72" "$ROOT/proc/cpuinfo"
  rm -rf "$ROOT$VENV"
  in_root cortex-a72 "python3 -m venv $VENV && $VENV/bin/pip install -q --disable-pip-version-check \
    --require-hashes --only-binary=:all: -r $SRC/$LOCK" || die "pip could not install $LOCK in the arm64 root"
  umount "$ROOT/proc/cpuinfo"
  echo "$STAMP" > "$ROOT/opt/tu3/.venv-stamp"
fi
in_root cortex-a72 "$VENV/bin/python -m pip freeze --disable-pip-version-check" > "$OUT/pip-freeze-aarch64.txt" || true

# --- doctor's config: a shared clip as the camera, zenoh on a port nobody else uses here
sed -e "s|^camera = .*|camera = \"/work/shared/data/sot/${CLIPS%%,*}\"|" \
    -e 's|^listen = \["tcp/127.0.0.1:7447"\]|listen = ["tcp/127.0.0.1:17447"]|' \
    "$REPO/app/default_config.toml" > "$ROOT/tmp/doctor.toml"

# --- x86 reference on this machine: both models, the same clips and frames
X86_CPU="x86 $(lscpu | sed -n 's/^Model name: *//p')"
say "x86 reference ($X86_CPU): bobby2 (fp32) and bobby2-int8"
(cd "$REPO" && nice -n 10 "$HOST_PYTHON" -m app.cli eval --dataset "$SHARED/data/sot" --sequences "$CLIPS" \
  --max-frames "$MAX_FRAMES" --trackers bobby2,bobby2-int8 --report "$OUT/eval-x86.json" --no-progress) \
  | grep -E '^(tracker|bobby2)'

FAILED=0
: > "$OUT/verdict.txt"
for cpu in $CPUS; do
  mount --bind "$OUT/cpuinfo-$cpu" "$ROOT/proc/cpuinfo"
  say "QEMU_CPU=$cpu: eval ($CLIPS, first $MAX_FRAMES frames each)"
  start=$(date +%s)
  in_root "$cpu" "nice -n 10 $VENV/bin/python -m app.cli eval --dataset /work/shared/data/sot --sequences $CLIPS \
    --max-frames $MAX_FRAMES --trackers bobby2,bobby2-int8 --report /tmp/eval-$cpu.json --no-progress" \
    | grep -E '^(tracker|bobby2)' || FAILED=1
  cp "$ROOT/tmp/eval-$cpu.json" "$OUT/eval-$cpu.json" || FAILED=1
  echo "(emulated: $(($(date +%s) - start)) s wall; means nothing for a Pi)"
  # Each model on arm against the same model on x86: int8 kernels differ by CPU (VNNI, dot-product),
  # so an int8 figure says nothing about fp32's and the other way round.
  "$HOST_PYTHON" - "$OUT/eval-x86.json" "$OUT/eval-$cpu.json" "$cpu" "$X86_CPU" <<'EOF' | tee -a "$OUT/verdict.txt" || FAILED=1
import json, sys
x86, arm = (json.load(open(sys.argv[1]))["trackers"], json.load(open(sys.argv[2]))["trackers"])
cpu, x86_cpu = sys.argv[3], sys.argv[4]
pi = {"cortex-a72": "Pi 4", "cortex-a76": "Pi 5"}.get(cpu, "arm")
fmt = lambda ao: "missing" if ao is None else f"{ao:.3f}"
bad = 0
for name, kind in (("bobby2", "fp32"), ("bobby2-int8", "int8")):
    ao, ref = arm.get(name, {}).get("AO"), x86.get(name, {}).get("AO")
    ok = ao is not None and ref is not None and abs(ao - ref) <= 0.01
    bad += not ok
    diff = "" if ao is None or ref is None else f", diff {ao - ref:+.4f}"
    print(f"{name} ({kind}): {cpu} ({pi}) AO {fmt(ao)} vs {x86_cpu} AO {fmt(ref)}{diff}: "
          f"{'OK' if ok else 'OFF by more than 0.01'}")
sys.exit(1 if bad else 0)
EOF
  say "QEMU_CPU=$cpu: sim --scenario pilot-mode"
  in_root "$cpu" "nice -n 10 $VENV/bin/python -m app.cli sim --scenario pilot-mode --no-progress --report /tmp/sim-$cpu.json" \
    | grep -v -E ' (INFO|WARNING) ' || FAILED=1
  say "QEMU_CPU=$cpu: doctor (no autopilot here: --skip link)"
  in_root "$cpu" "$VENV/bin/python -m app.cli doctor --config /tmp/doctor.toml --skip link" || FAILED=1
  umount "$ROOT/proc/cpuinfo"
done
say "verdict (AO, each model on arm vs the same model on x86; $CLIPS, first $MAX_FRAMES frames each)"
cat "$OUT/verdict.txt"
if [ "$FAILED" = 0 ]; then say "all held on: $CPUS"; else say "SOMETHING FAILED (see above)"; fi
exit "$FAILED"

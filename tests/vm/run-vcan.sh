#!/usr/bin/env bash
# Tier 3 (issue #7): boot the stock Debian kernel under qemu in software emulation (KVM
# hangs on these machines) with virtme-ng, create vcan0, and run the socketcan-marked
# tests there (tests/test_socketcan.py, tests/test_vm_vcan.py) with can-utils as peers.
#
#   tests/vm/run-vcan.sh [extra pytest args]
#
# Installs what it lacks: apt-get install qemu-system-x86 linux-image-amd64 can-utils
# busybox-static (virtme-ng's initramfs needs a static busybox), pip install virtme-ng
# into the venv ($QCAR_VENV, default .venv, which must already hold qcar). Logs go to
# $QCAR_VM_LOGDIR (default .vm-logs/), shared with the guest by --rwdir. Exit status:
# pytest's inside the VM, 99 if the VM never reported one.
set -euo pipefail
repo=$(cd "$(dirname "$0")/../.." && pwd)
cd "$repo"
venv=$(cd "${QCAR_VENV:-.venv}" && pwd)
logdir=${QCAR_VM_LOGDIR:-$repo/.vm-logs}
mkdir -p "$logdir"
logdir=$(cd "$logdir" && pwd)
need=()
command -v qemu-system-x86_64 >/dev/null || need+=(qemu-system-x86)
command -v candump >/dev/null || need+=(can-utils)
ls /boot/vmlinuz-* >/dev/null 2>&1 || need+=(linux-image-amd64)
[ -x /bin/busybox ] || need+=(busybox-static)
if [ ${#need[@]} -gt 0 ]; then
  echo "== apt-get install ${need[*]}"
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}" >/dev/null
fi
if [ ! -x "$venv/bin/vng" ]; then
  echo "== pip install virtme-ng"
  "$venv/bin/python" -m pip install -q --disable-pip-version-check virtme-ng 2>&1 | { grep -v '^WARNING: Location' || true; }
fi
kernel=$(ls /boot/vmlinuz-* | sort -V | tail -n1)
rm -f "$logdir/rc" "$logdir/pytest.log"
echo "== booting $kernel under qemu (software emulation) with virtme-ng; logs in $logdir"
start=$(date +%s)
# the repo and the venv may live under /tmp, which the guest would otherwise not share
PATH="$venv/bin:$PATH" timeout "${QCAR_VM_TIMEOUT:-2400}" "$venv/bin/vng" --disable-kvm --run "$kernel" \
  --memory 3G --cpus 2 --rwdir "$logdir" --rwdir "$repo" --rwdir "$venv" \
  --exec "$repo/tests/vm/inside.sh $logdir $venv $*" > "$logdir/vng.log" 2>&1 || true
rc=$(cat "$logdir/rc" 2>/dev/null || echo 99)
if [ -f "$logdir/pytest.log" ]; then tail -n 40 "$logdir/pytest.log"; else tail -n 40 "$logdir/vng.log"; fi
[ -f "$logdir/vm-frame-stats.json" ] && echo "== frame statistics: $logdir/vm-frame-stats.json"
echo "== VM tier: exit $rc in $(( $(date +%s) - start )) s"
exit "$rc"

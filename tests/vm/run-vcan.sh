#!/usr/bin/env bash
# Tier 3 (issue #7): boot the stock Debian kernel under qemu in software emulation (KVM
# hangs on these machines) with virtme-ng, create vcan0, and run the socketcan-marked
# tests there (tests/test_socketcan.py, tests/test_vm_vcan.py) with can-utils as peers.
#
#   tests/vm/run-vcan.sh [extra pytest args]
#
# Installs what it lacks (tests/vm/common.sh). Logs go to
# $QCAR_VM_LOGDIR (default .vm-logs/), shared with the guest by --rwdir. Exit status:
# pytest's inside the VM, 99 if the VM never reported one.
set -euo pipefail
. "$(dirname "$0")/common.sh"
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

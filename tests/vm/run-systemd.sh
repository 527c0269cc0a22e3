#!/usr/bin/env bash
# Tier 3 under systemd (#14): boot the stock Debian kernel under qemu with systemd as PID 1
# (virtme-ng --systemd) and run tests/test_vm_systemd.py there, as root, beside journald.
#
#   tests/vm/run-systemd.sh [extra pytest args]
#   QCAR_VM_TESTS="tests/test_socketcan.py tests/test_vm_vcan.py tests/test_vm_systemd.py" tests/vm/run-systemd.sh
#
# QCAR_VM_TESTS lists the test files the guest runs (default tests/test_vm_systemd.py). .ci/run gives it
# the vcan tier's files as well, in that order (the four-corner test leaves vcan0 in CAN FD): both VM tiers
# in one boot, which saves the vcan tier's own boot and install (about a minute under emulation).
#
# The guest's /etc and /var are overlays (written in the guest, never on the host). The test
# is started by a unit, qcar-vmtest.service, that this script puts in
# /usr/local/lib/systemd/system on the host for the length of the run (the guest boots from
# the host's root, read-only; no systemd runs on the host, and the unit has no [Install]).
# The boot asks for it with systemd.wants= (systemd-debug-generator), and it powers the guest
# off when it ends. Two things virtme-ng does not do under systemd, done here:
# - the guest's systemd believes it runs in docker (the shared root has /.dockerenv), so it
#   ignores the kernel command line (systemd.run= and systemd.wants= were silently dropped):
#   the option reaches it as $SYSTEMD_PROC_CMDLINE, an init environment variable the kernel
#   passes on;
# - virtme-ng's init, which mounts the --rwdir folders and the overlays, does not run:
#   tests/vm/systemd-mounts.sh (the unit's ExecStartPre) mounts them.
# Exit status: pytest's in the guest, 99 if it never reported one.
set -euo pipefail
. "$(dirname "$0")/common.sh"
unit=/usr/local/lib/systemd/system/qcar-vmtest.service
# The guest's boot-time systemd-tmpfiles-setup empties /tmp ("D /tmp" in tmp.conf): through the overlay, that
# walks the host's whole /tmp over 9p (CI's clone and venvs are there), which took over two minutes of
# the boot. This drop-in, in the guest's view of the same folder, leaves /tmp and /var/tmp alone.
tmpfiles=/usr/local/lib/systemd/system/systemd-tmpfiles-setup.service.d/qcar-vmtest.conf
mkdir -p "$(dirname "$unit")" "$(dirname "$tmpfiles")"
trap 'rm -f "$unit" "$tmpfiles"; rmdir "$(dirname "$tmpfiles")" 2>/dev/null || true' EXIT
cat > "$tmpfiles" <<'DROPIN'
[Service]
ExecStart=
ExecStart=systemd-tmpfiles --create --remove --boot --exclude-prefix=/dev --exclude-prefix=/tmp --exclude-prefix=/var/tmp
DROPIN
rm -f "$logdir/rc-systemd" "$logdir/systemd.log"
cat > "$unit" <<UNIT
[Unit]
Description=qcar VM test: qcar-ctrl@FL under systemd
After=systemd-journald.service
SuccessAction=poweroff-force
FailureAction=poweroff-force

[Service]
Type=oneshot
TimeoutStartSec=infinity
ExecStartPre=/bin/sh $repo/tests/vm/systemd-mounts.sh
Environment="QCAR_VM_TESTS=${QCAR_VM_TESTS:-tests/test_vm_systemd.py}"
ExecStart=/bin/sh $repo/tests/vm/systemd-inside.sh $logdir $venv $*
StandardOutput=journal+console
UNIT
echo "== booting $kernel with systemd as PID 1 (software emulation); logs in $logdir"
start=$(date +%s)
PATH="$venv/bin:$PATH" timeout "${QCAR_VM_TIMEOUT:-2400}" "$venv/bin/vng" --disable-kvm --systemd --run "$kernel" \
  --memory 3G --cpus 2 --rwdir "$repo" --rwdir "$venv" --rwdir "$logdir" \
  --overlay-rwdir /etc --overlay-rwdir /var \
  --append "SYSTEMD_PROC_CMDLINE=systemd.wants=qcar-vmtest.service" < /dev/null > "$logdir/vng-systemd.log" 2>&1 || true
rc=$(cat "$logdir/rc-systemd" 2>/dev/null || echo 99)
if [ -f "$logdir/systemd.log" ]; then tail -n 40 "$logdir/systemd.log"; else tail -n 40 "$logdir/vng-systemd.log"; fi
echo "== VM systemd tier: exit $rc in $(( $(date +%s) - start )) s"
exit "$rc"

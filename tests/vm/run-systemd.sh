#!/usr/bin/env bash
# Tier 3 with systemd as init: boot the stock Debian kernel under qemu (software
# emulation) with `vng --systemd`; systemd runs tests/vm/systemd-inside.sh as a
# transient service from the kernel command line (systemd.run=, then power-off), which
# creates vcan0 and runs tests/test_vm_systemd.py: qcar-ctrl@FL started, reloaded,
# restarted by its watchdog and stopped by systemd, against qcar-plant.
#
#   tests/vm/run-systemd.sh [extra pytest args]
#
# The unit runs a plain install of qcar, as an operator deploys it: `pip install $repo`
# into $QCAR_DEPLOY_VENV (default /opt/qcar-vm/venv; not under /tmp or a home, which the
# hardened unit cannot see). Installs what else it lacks (tests/vm/common.sh). Logs go to
# $QCAR_VM_LOGDIR (default .vm-logs/), systemd-*. Exit status: pytest's inside the VM, 99
# if the VM never reported one.
set -euo pipefail
. "$(dirname "$0")/common.sh"
deploy=${QCAR_DEPLOY_VENV:-/opt/qcar-vm/venv}
echo "== plain install of qcar into $deploy (what the unit runs)"
[ -x "$deploy/bin/python" ] || python3 -m venv "$deploy"
"$deploy/bin/python" -m pip install -q --disable-pip-version-check --force-reinstall --no-deps "$repo" 2>&1 \
  | { grep -v '^WARNING: Location' || true; }
"$deploy/bin/python" -m pip install -q --disable-pip-version-check "$repo" 2>&1 | { grep -v '^WARNING: Location' || true; }
chmod -R a+rX "$deploy"
printf '%s\n' "$*" > "$logdir/systemd-pytest-args"
rm -f "$logdir/systemd-rc" "$logdir/systemd-pytest.log"
echo "== booting $kernel under qemu with systemd as init; logs in $logdir"
start=$(date +%s)
PATH="$venv/bin:$PATH" timeout "${QCAR_VM_TIMEOUT:-2400}" "$venv/bin/vng" --disable-kvm --run "$kernel" --systemd \
  --memory 3G --cpus 2 --rwdir "$logdir" --rwdir "$repo" --rwdir "$venv" --overlay-rwdir /etc \
  --append "systemd.run=$repo/tests/vm/systemd-inside.sh" \
  --append "systemd.run_success_action=poweroff" --append "systemd.run_failure_action=poweroff" \
  --append "qcar.logdir=$logdir" --append "qcar.venv=$venv" --append "qcar.deploy=$deploy" \
  < /dev/null > "$logdir/vng-systemd.log" 2>&1 || true
rc=$(cat "$logdir/systemd-rc" 2>/dev/null || echo 99)
if [ -f "$logdir/systemd-pytest.log" ]; then tail -n 40 "$logdir/systemd-pytest.log"; else tail -n 60 "$logdir/vng-systemd.log"; fi
[ -f "$logdir/vm-systemd-figures.json" ] && echo "== figures: $logdir/vm-systemd-figures.json" && cat "$logdir/vm-systemd-figures.json"
echo "== VM tier (systemd): exit $rc in $(( $(date +%s) - start )) s"
exit "$rc"

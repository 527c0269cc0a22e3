#!/bin/sh
# Runs inside the systemd guest (from qcar-vmtest.service): vcan0 up, then tests/test_vm_systemd.py.
# Args: LOGDIR VENV [pytest args]
logdir=$1
venv=$2
shift 2
cd "$(dirname "$0")/../.." || exit 98
{
  set -x
  modprobe vcan && ip link add dev vcan0 type vcan && ip link set vcan0 up || { echo 97 > "$logdir/rc-systemd"; exit 97; }
  systemctl is-system-running || true
  set +x
  export PATH="$venv/bin:$PATH" QCAR_REQUIRE_SYSTEMD=1 QCAR_VM_LOGDIR="$logdir" PYTHONUNBUFFERED=1 HOME="$logdir/home"
  mkdir -p "$HOME"
  "$venv/bin/python" -m pytest -p no:cacheprovider -q -rA tests/test_vm_systemd.py "$@"
  echo $? > "$logdir/rc-systemd"
} > "$logdir/systemd.log" 2>&1

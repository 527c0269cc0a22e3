#!/bin/sh
# Runs inside the systemd guest (from qcar-vmtest.service): vcan0 up, then $QCAR_VM_TESTS
# (default tests/test_vm_systemd.py; .ci/run adds the vcan tier's files: one boot for both tiers).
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
  export QCAR_REQUIRE_VCAN=1  # the vcan tier's tests too, when QCAR_VM_TESTS names them (one boot for both)
  # shellcheck disable=SC2086  # a list of test files
  "$venv/bin/python" -m pytest -p no:cacheprovider -q -rA ${QCAR_VM_TESTS:-tests/test_vm_systemd.py} "$@"
  echo $? > "$logdir/rc-systemd"
} > "$logdir/systemd.log" 2>&1

#!/bin/sh
# Runs inside the virtme-ng guest: vcan0 up, then the socketcan tests. Args: LOGDIR VENV [pytest args]
logdir=$1
venv=$2
shift 2
cd "$(dirname "$0")/../.." || exit 98
{
  set -x
  modprobe vcan && ip link add dev vcan0 type vcan && ip link set vcan0 up || { echo 97 > "$logdir/rc"; exit 97; }
  ip -details link show vcan0
  set +x
  export PATH="$venv/bin:$PATH" QCAR_REQUIRE_VCAN=1 QCAR_VM_LOGDIR="$logdir" PYTHONUNBUFFERED=1 HOME="$logdir/home"
  mkdir -p "$HOME"
  "$venv/bin/python" -m pytest -m socketcan -p no:cacheprovider -q -rA tests/test_socketcan.py tests/test_vm_vcan.py "$@"
  echo $? > "$logdir/rc"
} > "$logdir/pytest.log" 2>&1

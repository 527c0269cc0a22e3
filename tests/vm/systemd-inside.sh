#!/bin/sh
# Run by systemd inside the guest (kernel command line systemd.run=): vcan0 up, then
# tests/test_vm_systemd.py. Its arguments come on the kernel command line (qcar.logdir=,
# qcar.venv=, qcar.deploy=), extra pytest arguments in LOGDIR/systemd-pytest-args.
arg() { tr ' ' '\n' < /proc/cmdline | sed -n "s/^qcar\.$1=//p" | tail -n 1; }
logdir=$(arg logdir)
venv=$(arg venv)
deploy=$(arg deploy)
cd "$(dirname "$0")/../.." || exit 98
{
  set -x
  modprobe vcan && ip link add dev vcan0 type vcan && ip link set vcan0 up || { echo 97 > "$logdir/systemd-rc"; exit 97; }
  systemctl --version | head -n 1
  set +x
  export PATH="$venv/bin:$PATH" QCAR_REQUIRE_VCAN=1 QCAR_REQUIRE_SYSTEMD=1 QCAR_VM_LOGDIR="$logdir" \
    QCAR_DEPLOY_VENV="$deploy" PYTHONUNBUFFERED=1 HOME="$logdir/home"
  mkdir -p "$HOME"
  # shellcheck disable=SC2046
  "$venv/bin/python" -m pytest -m socketcan -p no:cacheprovider -q -rA -s tests/test_vm_systemd.py \
    $(cat "$logdir/systemd-pytest-args" 2>/dev/null)
  echo $? > "$logdir/systemd-rc"
} > "$logdir/systemd-pytest.log" 2>&1

# Sourced by tests/vm/run-vcan.sh: sets repo, venv, logdir and
# kernel, and installs what the VM tier lacks: apt-get install qemu-system-x86
# linux-image-amd64 can-utils busybox-static (virtme-ng's initramfs needs a static busybox),
# pip install virtme-ng (pinned by requirements/vm-lock.txt) into the venv ($QCAR_VENV, default .venv, which must already hold qcar).
repo=$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)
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
  "$venv/bin/python" -m pip install -q --disable-pip-version-check -c requirements/vm-lock.txt virtme-ng 2>&1 | { grep -v '^WARNING: Location' || true; }
fi
kernel=$(ls /boot/vmlinuz-* | sort -V | tail -n1)

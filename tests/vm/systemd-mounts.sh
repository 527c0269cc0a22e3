#!/bin/sh
# ExecStartPre of qcar-vmtest.service in the systemd guest. virtme-ng's own init, which mounts
# the --rwdir folders and the --overlay-rwdir overlays, does not run when systemd is PID 1, so
# this does what it would: every virtme_initmountN= of the kernel command line (9p or virtiofs,
# ro or rw) at its guest path, and a tmpfs-backed overlay over every virtme_rw_overlayN= path.
set -eu
for arg in $(cat /proc/cmdline); do
  case "$arg" in
    virtme_initmount[0-9]*_fstype=*|virtme_initmount[0-9]*_access=*) ;;
    virtme_initmount[0-9]*=*)
      key=${arg%%=*}; path=/${arg#*=}
      fstype=$(tr ' ' '\n' < /proc/cmdline | sed -n "s/^${key}_fstype=//p")
      access=$(tr ' ' '\n' < /proc/cmdline | sed -n "s/^${key}_access=//p")
      tag=virtme.${key#virtme_}
      if [ "$fstype" = virtiofs ]; then
        mount -n -t virtiofs -o "$access" "$tag" "$path"
      else
        mount -n -t 9p -o "$access,version=9p2000.L,trans=virtio,access=any,msize=524288" "$tag" "$path"
      fi
      echo "mounted $tag ($fstype, $access) at $path" ;;
    virtme_rw_overlay[0-9]*=*)
      key=${arg%%=*}; path=${arg#*=}
      work=/run/qcar-vmtest/$key
      mkdir -p "$work"
      mount -t tmpfs tmpfs "$work"
      mkdir -p "$work/upper" "$work/work"
      mount -t overlay overlay -o "lowerdir=$path,upperdir=$work/upper,workdir=$work/work" "$path"
      echo "overlay (tmpfs) over $path" ;;
  esac
done

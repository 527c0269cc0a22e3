#!/bin/sh
# ExecStartPre of qcar-vmtest.service in the systemd guest. virtme-ng's own init, which mounts
# the --rwdir folders and the --overlay-rwdir overlays, does not run when systemd is PID 1, so
# this does what it would: first a tmpfs-backed overlay over every virtme_rw_overlayN= path
# (virtme-ng's defaults include /tmp), then every virtme_initmountN= (9p or virtiofs, ro or rw)
# at its guest path, in that order, so an overlay never hides a folder mounted inside it.
set -eu
args=$(tr ' ' '\n' < /proc/cmdline)
for arg in $args; do
  case "$arg" in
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
for arg in $args; do
  case "$arg" in
    virtme_initmount[0-9]*_fstype=*|virtme_initmount[0-9]*_access=*) ;;
    virtme_initmount[0-9]*=*)
      key=${arg%%=*}; path=/${arg#*=}
      fstype=$(echo "$args" | sed -n "s/^${key}_fstype=//p")
      access=$(echo "$args" | sed -n "s/^${key}_access=//p")
      tag=virtme.${key#virtme_}
      mkdir -p "$path" 2>/dev/null || true  # inside an overlay the mount point may need making
      if [ "$fstype" = virtiofs ]; then
        mount -n -t virtiofs -o "$access" "$tag" "$path"
      else
        mount -n -t 9p -o "$access,version=9p2000.L,trans=virtio,access=any,msize=524288" "$tag" "$path"
      fi
      echo "mounted $tag ($fstype, $access) at $path" ;;
  esac
done

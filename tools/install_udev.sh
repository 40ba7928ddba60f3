#!/usr/bin/env bash
# Install the udev rules for the K10CR1 stage and the sensor's USB bridge
# (udev/99-politof.rules): copy them to /etc/udev/rules.d (POLITOF_UDEV_DIR overrides),
# then reload the rules and re-trigger the attached devices.  Run as root on the robot:
#   sudo bash tools/install_udev.sh
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
dest="${POLITOF_UDEV_DIR:-/etc/udev/rules.d}"
log() { printf '[install-udev] %s\n' "$*" >&2; }

mkdir -p "$dest"
install -m 0644 "$here/udev/99-politof.rules" "$dest/99-politof.rules"
log "installed $dest/99-politof.rules"
if command -v udevadm >/dev/null && [ -S /run/udev/control ]; then
  udevadm control --reload-rules
  udevadm trigger --subsystem-match=tty --subsystem-match=usb
  log "rules reloaded; re-plug the devices if /dev/politof_stage does not appear"
else
  log "no running udev here (a container?): the rules apply where udev runs, after" \
      "'udevadm control --reload-rules && udevadm trigger' or a reboot"
fi

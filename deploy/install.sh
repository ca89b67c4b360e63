#!/usr/bin/env bash
# Install selfprotect as a systemd service on the companion computer (run as root from a clone):
#   sudo deploy/install.sh            # venv under /opt/selfprotect/venv, unit, config, udev rule
#   PREFIX=/srv/selfprotect sudo -E deploy/install.sh   # elsewhere: the unit's paths follow
#   PREFIX=... deploy/install.sh --print-unit           # show the unit it would install (no root)
# Re-running upgrades the code and keeps an existing /etc/selfprotect/selfprotect.toml; restart
# the service (systemctl restart selfprotect) to run the new code.
set -euo pipefail

PREFIX=${PREFIX:-/opt/selfprotect}
PYTHON=${PYTHON:-python3}
SRC=$(cd "$(dirname "$0")/.." && pwd)

# The unit names /opt/selfprotect (ExecStart, Documentation): rewrite it for another PREFIX.
render_unit() {
  sed "s#/opt/selfprotect#${PREFIX%/}#g" "$SRC/deploy/selfprotect.service"
}

if [[ ${1:-} == "--print-unit" ]]; then
  render_unit
  exit 0
fi

if [[ $EUID -ne 0 ]]; then
  echo "install.sh: run as root (sudo $0)" >&2
  exit 1
fi
"$PYTHON" -c 'import sys; sys.exit(sys.version_info < (3, 11))' \
  || { echo "install.sh: Python 3.11 or newer is needed ($PYTHON)" >&2; exit 1; }

# A dedicated system user that may open serial ports (dialout) and nothing else.
if ! id selfprotect >/dev/null 2>&1; then
  useradd --system --home-dir /var/lib/selfprotect --no-create-home \
          --shell /usr/sbin/nologin --groups dialout selfprotect
fi

install -d -m 0755 "$PREFIX"
"$PYTHON" -m venv "$PREFIX/venv"
"$PREFIX/venv/bin/python" -m pip install --quiet --upgrade pip
"$PREFIX/venv/bin/python" -m pip install --quiet "$SRC"
install -m 0644 "$SRC/README.md" "$PREFIX/README.md"

install -d -m 0750 -g selfprotect /etc/selfprotect
if [[ ! -e /etc/selfprotect/selfprotect.toml ]]; then
  install -m 0640 -g selfprotect "$SRC/deploy/selfprotect.toml" /etc/selfprotect/selfprotect.toml
else
  echo "keeping the existing /etc/selfprotect/selfprotect.toml"
fi
# Check the configuration before the service ever starts with it, as the service's user (so it
# can read it) and with the service's kernel cache: this also compiles the perception and
# solver kernels once, so the first start loads them instead of compiling (see the unit's
# CacheDirectory=).
install -d -m 0750 -o selfprotect -g selfprotect /var/cache/selfprotect
runuser -u selfprotect -- env NUMBA_CACHE_DIR=/var/cache/selfprotect/numba \
  "$PREFIX/venv/bin/selfprotect" run --config /etc/selfprotect/selfprotect.toml --check

render_unit > /etc/systemd/system/selfprotect.service
chmod 0644 /etc/systemd/system/selfprotect.service
install -m 0644 "$SRC/deploy/99-lms291.rules" /etc/udev/rules.d/99-lms291.rules
udevadm control --reload || true
udevadm trigger --subsystem-match=tty || true

systemd-analyze verify /etc/systemd/system/selfprotect.service
systemctl daemon-reload
systemctl enable selfprotect.service
echo "installed. Start with: systemctl start selfprotect (restart after an upgrade);"
echo "follow with: journalctl -fu selfprotect"

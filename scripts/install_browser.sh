#!/usr/bin/env sh
# Headless Chromium + chromedriver for the demo-page browser test (Debian packages). Idempotent:
# does nothing when both binaries are present; needs root (or passwordless sudo) otherwise.
set -eu
if [ -x /usr/bin/chromium ] && [ -x /usr/bin/chromedriver ]; then
	exit 0
fi
SUDO=""
if [ "$(id -u)" != "0" ]; then
	if command -v sudo >/dev/null 2>&1; then SUDO="sudo -n"; else
		echo "install_browser.sh: not root and no sudo; install chromium and chromium-driver yourself" >&2
		exit 1
	fi
fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends chromium chromium-driver >/dev/null

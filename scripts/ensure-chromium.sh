#!/usr/bin/env bash
# The browser tests drive Debian's chromium (never a downloaded browser). Install it when it is
# missing and this user may install packages; otherwise stop at once with the command to run.
set -euo pipefail
if command -v chromium >/dev/null 2>&1; then
  exit 0
fi
if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
  echo "installing Debian's chromium for the browser tests (apt-get install chromium)" >&2
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
  exit 0
fi
echo "the browser tests need Debian's chromium: run 'sudo apt-get install chromium', then 'make test' again" >&2
exit 1

#!/usr/bin/env bash
# Install the Debian packages ffls can use, when running as root and they are missing.
# Nothing here is required for correctness: without libllvm19 Mitsuba renders with its scalar
# back end; without chromium the browser test of the report skips with a message.
set -u
want=()
for pkg in libllvm19 chromium; do
  dpkg -s "$pkg" >/dev/null 2>&1 || want+=("$pkg")
done
[ ${#want[@]} -eq 0 ] && exit 0
if [ "$(id -u)" -ne 0 ] || ! command -v apt-get >/dev/null 2>&1; then
  echo "note: not root or no apt-get; skipping Debian packages: ${want[*]}" >&2
  exit 0
fi
echo "installing Debian packages: ${want[*]}" >&2
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq >/dev/null 2>&1 || true
apt-get install -y -qq "${want[@]}" >/dev/null 2>&1 || echo "warning: apt-get install ${want[*]} failed" >&2
exit 0

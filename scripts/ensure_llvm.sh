#!/usr/bin/env bash
# Make sure a system libLLVM >= 16 exists for Mitsuba's LLVM variants (Dr.Jit aborts the
# process with Debian 12's default LLVM 15). Installs one with apt when run as root;
# otherwise says what to install. Never fails the set-up (`make demo` falls back to the
# slow scalar variant), but then the render tests FAIL in `make test` unless the developer
# skips them explicitly with MOLDSIM_SKIP_RENDER=1 (see tests/conftest.py).
set -u
have=""
for f in /usr/lib/x86_64-linux-gnu/libLLVM*.so* /usr/lib/aarch64-linux-gnu/libLLVM*.so* /usr/lib/llvm-*/lib/libLLVM*.so* /usr/local/lib/libLLVM*.so*; do
  [ -e "$f" ] || continue
  v=$(basename "$f" | sed -nE 's/^libLLVM[-.]?(so\.)?([0-9]+).*/\2/p')
  [ -n "$v" ] && [ "$v" -ge 16 ] && have="$f"
done
if [ -n "$have" ]; then
  echo "libLLVM >= 16: $have"
  exit 0
fi
if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
  for pkg in libllvm19 libllvm18 libllvm17 libllvm16; do
    if apt-cache show "$pkg" >/dev/null 2>&1 || { apt-get update -qq >/dev/null 2>&1 && apt-cache show "$pkg" >/dev/null 2>&1; }; then
      echo "installing $pkg (Mitsuba's LLVM renderer needs libLLVM >= 16)"
      DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "$pkg" >/dev/null && exit 0
    fi
  done
fi
echo "moldsim: no libLLVM >= 16 found. Install one (Debian/Ubuntu: sudo apt-get install libllvm19)," \
     "or set DRJIT_LIBLLVM_PATH to it; until then rendering falls back to the slow scalar variant" \
     "and the render tests fail (MOLDSIM_SKIP_RENDER=1 skips them on purpose)." >&2
exit 0

#!/usr/bin/env bash
# Fails when the build used a Debian package that scripts/install-deps.sh does not install.
#
# A clean clone on a development machine still sees every package installed there by hand,
# so a missing install step only shows on a fresh machine. This script closes that gap: it
# maps every system header the compiler read (`ninja -t deps`) and every library CMake found
# (CMakeCache.txt) to the Debian package that owns it (`dpkg -S`), and checks that each
# package is listed in install-deps.sh or pulled in through its Depends
# (`apt-cache depends --recurse`). Run by `make test` after the build.
#
# usage: scripts/check-deps.sh [BUILD_DIR]        (default: build)
set -euo pipefail
cd "$(dirname "$0")/.."
build=${1:-build}

if [[ ! -f $build/build.ninja ]]; then
  echo "check-deps: $build/build.ninja not found (build first: make build)" >&2
  exit 1
fi
if ! command -v dpkg >/dev/null || ! command -v apt-cache >/dev/null; then
  echo "check-deps: dpkg/apt-cache not found: not a Debian machine, nothing checked"
  exit 0
fi

listed=$(sed -n '/^PACKAGES=(/,/^)/p' scripts/install-deps.sh | sed '1d;$d' | sed 's/#.*//' \
         | tr -s ' \n' '\n' | sed '/^$/d' | sort -u)

# Every file under /usr the build read: headers from the compiler's depfiles, libraries
# from the cache (find_library results and pkg-config link lines; FindMPI lists its
# libraries in brackets, "[/usr/.../libmpi_cxx.so][/usr/.../libmpi.so]").
files=$( { ninja -C "$build" -t deps 2>/dev/null | awk '/^    \/usr\//{print $1}'
           grep -oE '/usr/[^][;" ]+\.(so|a)(\.[0-9.]+)?' "$build/CMakeCache.txt" || true; } \
         | sort -u | xargs -r realpath -e 2>/dev/null | sort -u)
if [[ -z $files ]]; then
  echo "check-deps: no dependency records in $build (was it built with Ninja?)" >&2
  exit 1
fi

# file -> owning package; dpkg -S prints "pkg:arch: /path" or "pkg1, pkg2: /path". On a
# merged-/usr system a library the build saw as /usr/lib/X may be known to dpkg as /lib/X.
owner_lines() { xargs -r dpkg -S 2>/dev/null | grep -v '^diversion' || true; }
lines=$(echo "$files" | owner_lines)
owned=$(echo "$lines" | sed -n 's/^[^/]*: \(\/.*\)$/\1/p' | sort -u)
rest=$(comm -23 <(echo "$files") <(echo "$owned"))
unowned=""
if [[ -n $rest ]]; then
  merged=$(echo "$rest" | sed -n 's|^/usr/|/|p' | owner_lines)
  lines=$(printf '%s\n%s\n' "$lines" "$merged")
  found=$(echo "$merged" | sed -n 's/^[^/]*: \/\(.*\)$/\/usr\/\1/p' | sort -u)
  unowned=$(comm -23 <(echo "$rest") <(echo "$found") | sed '/^$/d')
fi
owners=$(echo "$lines" | sed 's/: \/.*$//' | tr ',' '\n' | sed 's/^ *//; s/:.*$//' | sed '/^$/d' | sort -u)

closure=$(apt-cache depends --recurse --no-recommends --no-suggests --no-conflicts \
            --no-breaks --no-replaces --no-enhances $listed 2>/dev/null \
          | grep -v '^ ' | sed 's/:.*//' | sort -u)
if [[ -z $closure ]]; then
  echo "check-deps: apt-cache depends gave nothing for install-deps.sh's packages" >&2
  exit 1
fi

missing=$(comm -23 <(echo "$owners") <(echo "$closure"))
status=0
if [[ -n $missing ]]; then
  echo "check-deps: the build used packages that scripts/install-deps.sh does not install" >&2
  echo "check-deps: (present here by hand, absent on a fresh machine); add them to PACKAGES:" >&2
  for p in $missing; do
    used_by=$(echo "$lines" | grep -E "(^|, )$p(:[a-z0-9]+)?(,|:)" | sed 's/^.*: //' | head -3 \
              | tr '\n' ' ')
    echo "  $p   (e.g. $used_by)" >&2
  done
  status=1
fi
if [[ -n $unowned ]]; then
  echo "check-deps: files the build used that no Debian package owns (installed by hand?):" >&2
  echo "$unowned" | sed 's/^/  /' >&2
  status=1
fi
if ((status == 0)); then
  echo "check-deps: $(echo "$owners" | wc -l) packages used by the build, all installed by install-deps.sh"
fi
exit $status

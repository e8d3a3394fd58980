#!/bin/sh
# Entrypoint of the octo-ftc image: run the command ("ftc ..." by default) as the
# unprivileged user of the image, never as root.
#
# Started as root (docker's default), it first hands that user the output directories
# listed in OCTO_FTC_OUTPUT_DIRS (default "/work /logs") where root owns them: a bind
# mount such as -v "$PWD/ftc-demo:/work/ftc-demo" makes docker create a missing host
# directory as root, which the unprivileged user could not write. Only what root owns is
# changed (such a directory, files of an earlier run as root); then it drops to the user
# with setpriv (util-linux), keeping CAP_SYS_NICE when the container was given it
# (cap_add: SYS_NICE), so the daemon can still take its SCHED_FIFO priority.
# Started as another user (docker run --user UID:GID) it runs the command as that user;
# numba only uses a cache directory it can write, so such a user gets a copy of the
# kernels compiled at build time (in TMPDIR) instead of compiling them again.
set -eu
user="${OCTO_FTC_USER:-ftc}"
if [ "$(id -u)" != 0 ]; then
    cache="${NUMBA_CACHE_DIR:-}"
    if [ -n "$cache" ] && [ -d "$cache" ] && ! [ -w "$cache" ]; then
        copy="${TMPDIR:-/tmp}/octo-ftc-numba-$(id -u)"
        [ -d "$copy" ] || cp -R "$cache" "$copy"
        export NUMBA_CACHE_DIR="$copy"
    fi
    exec "$@"
fi
for dir in ${OCTO_FTC_OUTPUT_DIRS:-/work /logs}; do
    if [ -d "$dir" ]; then
        find "$dir" -xdev -user 0 -exec chown "$user:$user" {} +
    fi
done
HOME="$(getent passwd "$user" | cut -d: -f6)"
export HOME USER="$user" LOGNAME="$user"
caps=""
cap_eff="$(sed -n 's/^CapEff:[[:space:]]*//p' /proc/self/status)"
if [ -n "$cap_eff" ] && [ $(( (0x$cap_eff >> 23) & 1 )) = 1 ]; then  # 23: CAP_SYS_NICE
    caps="--inh-caps=+sys_nice --ambient-caps=+sys_nice"
fi
# shellcheck disable=SC2086  # $caps is two words or none
exec setpriv --reuid="$user" --regid="$user" --init-groups $caps -- "$@"

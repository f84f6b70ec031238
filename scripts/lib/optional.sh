# What scripts/test-gpu and scripts/test-aarch64 share about a dependency
# that may be missing (sourced, not run): the `--or-skip` flag, installing
# packages with apt-get as root (retrying after `apt-get update`), and the
# exit: skipped (said on stdout, and logged to $P2NET_SKIP_LOG for
# scripts/test's summary) or failed.
#
#   source scripts/lib/optional.sh
#   optional_init GROUP WHAT "$@"    parses [--or-skip]; GROUP is the summary's
#                                    (gpu, aarch64), WHAT names the tests
#   optional_apt_install [OPTION] PACKAGE...
#                                    as root with apt-get; else does nothing
#   optional_missing WHY [has]       exits: skipped with --or-skip, else failed;
#                                    `has` (the machine has the thing, the
#                                    tests still cannot run) fails under CI=true

optional_init() {
    optional_group=$1
    optional_what=$2
    optional_script=scripts/$(basename "$0")
    shift 2
    optional_or_skip=false
    case "${1:-}" in
        --or-skip) optional_or_skip=true ;;
        "") ;;
        *) echo "usage: $optional_script [--or-skip]" >&2; exit 2 ;;
    esac
}

optional_apt_install() {
    if [ "$(id -u)" = 0 ] && command -v apt-get > /dev/null; then
        echo "== installing: apt-get install $*"
        _optional_install() {
            DEBIAN_FRONTEND=noninteractive apt-get install -y -q "$@" > /dev/null
        }
        _optional_install "$@" || { apt-get update -q > /dev/null && _optional_install "$@"; } || true
    fi
}

optional_missing() {
    local why=$1 has=${2:-}
    if [ "$has" = has ] && [ "${CI:-}" = true ]; then
        echo "$optional_script: in CI this machine must run $optional_what, but: $why" >&2
        exit 1
    fi
    if $optional_or_skip; then
        echo "skipped: $optional_what ($optional_script): $why"
        if [ -n "${P2NET_SKIP_LOG:-}" ]; then
            printf '%s\t%s\t%s\t%s\n' "$optional_group" "$(uname -m)" \
                "$optional_what ($optional_script)" "$why" >> "$P2NET_SKIP_LOG"
        fi
        exit 0
    fi
    echo "$optional_script: $why" >&2
    exit 1
}

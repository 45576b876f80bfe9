# Sourced by tools/setup.sh and tools/test.sh: named steps that print their seconds, and steps run side by side.
# STEP_LABEL (set by the script sourcing this) starts each printed line: "setup", "test.sh".

step() {  # step NAME COMMAND...: run, print its duration
    local t0=$SECONDS; "${@:2}"; echo "${STEP_LABEL}: $1 took $((SECONDS - t0)) s"
}

together() {  # together NAME COMMAND... [-- NAME COMMAND...]...: run the steps at once; print each one's log and duration
    local logs; logs=$(mktemp -d)
    local names=() pids=() cmd=()
    run_one() { local name=$1; shift; step "$name" "$@" >"$logs/${#names[@]}.log" 2>&1 & pids+=($!); names+=("$name"); }
    for arg in "$@" --; do
        if [ "$arg" = -- ]; then run_one "${cmd[@]}"; cmd=(); else cmd+=("$arg"); fi
    done
    local failed=0
    for i in "${!pids[@]}"; do
        wait "${pids[$i]}" || { echo "${STEP_LABEL}: ${names[$i]} FAILED:" >&2; failed=1; }
        cat "$logs/$i.log"
    done
    rm -rf "$logs"
    [ "$failed" = 0 ] || exit 2
}

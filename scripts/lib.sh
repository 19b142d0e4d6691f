# Shell functions the project's scripts share (sourced, never run).

# Build the release binary (extra arguments go to `cargo build`) and print its path: where
# cargo puts it, so CARGO_TARGET_DIR and a configured target-dir are honoured.
release_binary() {
    cargo build --release --quiet "$@" || return
    printf '%s/release/ppybench\n' "$(cargo metadata --format-version 1 --no-deps |
        python3 -c 'import json,sys; print(json.load(sys.stdin)["target_directory"])')"
}

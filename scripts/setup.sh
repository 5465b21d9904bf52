# Shared set-up steps of scripts/demo and scripts/test: each installs what is missing and does
# nothing when it is already there, so both scripts can be run again and again.

ensure_rust() {
    if ! command -v cargo >/dev/null 2>&1 && [ -x "$HOME/.cargo/bin/cargo" ]; then
        export PATH="$HOME/.cargo/bin:$PATH"
    fi
    if ! command -v cargo >/dev/null 2>&1; then
        echo "holorig needs a Rust toolchain (1.95 or newer, edition 2024): install it with rustup, then run this again." >&2
        exit 1
    fi
}

ensure_nextest() {
    if ! cargo nextest --version >/dev/null 2>&1; then
        echo "installing cargo-nextest from crates.io"
        cargo install --locked cargo-nextest
    fi
}

ensure_shared_data() {
    local cal="${HOLORIG_K4A_CALIBRATION:-$(pwd)/../shared/data/k4a/pyk4a-calibration.json}"
    if [ ! -f "$cal" ]; then
        echo "missing the Azure Kinect calibration the synthetic rig uses: $cal" >&2
        echo "(the project's shared data sits beside the checkout; or set HOLORIG_K4A_CALIBRATION to a calibration.json)" >&2
        exit 1
    fi
}

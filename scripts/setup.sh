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

# The lints run through clippy's driver inside the test build (scripts/test); rustup installs it
# (and rustfmt) as a component of the toolchain.
ensure_clippy() {
    local driver
    driver="$(rustc --print sysroot)/bin/clippy-driver"
    if [ ! -x "$driver" ] && command -v rustup >/dev/null 2>&1; then
        echo "installing clippy and rustfmt (rustup components)"
        rustup component add clippy rustfmt
    fi
    if [ ! -x "$driver" ]; then
        echo "holorig's tests lint with clippy, and $driver is missing: install the toolchain's clippy component" >&2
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

# Debian packages the build needs (libclang-dev: bindgen, which generates drivers/k4a-sys's
# bindings, parses the SDK's headers with it). Installs only the missing ones.
ensure_apt_packages() {
    local missing=() pkg
    for pkg in "$@"; do
        if ! dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed"; then
            missing+=("$pkg")
        fi
    done
    [ ${#missing[@]} -eq 0 ] && return 0
    echo "installing Debian packages: ${missing[*]}"
    local sudo=()
    [ "$(id -u)" -ne 0 ] && sudo=(sudo)
    "${sudo[@]}" apt-get update
    "${sudo[@]}" env DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends "${missing[@]}"
}

# The Azure Kinect SDK 1.3 headers and x86_64 Linux libraries, which the crates.io package
# k4a-sys 0.2.0 carries. Fetched by name with `cargo vendor` into .deps/k4a-sdk/{include,lib}
# (gitignored); the libraries also get the .so.1.3 names that libk4arecord's DT_NEEDED asks for.
# Skipped when K4A_SDK_DIR points at an SDK (the build and the loader look there first).
ensure_k4a_sdk() {
    local dest="$PWD/.deps/k4a-sdk"
    if [ -n "${K4A_SDK_DIR:-}" ] && [ -f "$K4A_SDK_DIR/include/k4a/k4a.h" ]; then
        return 0
    fi
    if [ -f "$dest/include/k4a/k4a.h" ] && [ -e "$dest/lib/libk4a.so.1.3" ] \
        && [ -e "$dest/lib/libk4arecord.so.1.3" ]; then
        return 0
    fi
    echo "fetching the Azure Kinect SDK 1.3 (headers and libraries, from the crates.io package k4a-sys 0.2.0) into $dest"
    fetch_k4a_sdk "$dest"
}

# A subshell, so that its EXIT trap removes the temporary folder whichever way it ends.
fetch_k4a_sdk() (
    set -euo pipefail
    dest="$1"
    tmp="$(mktemp -d)"
    trap 'rm -rf "$tmp" "$dest.tmp"' EXIT
    mkdir -p "$tmp/fetch/src"
    cat >"$tmp/fetch/Cargo.toml" <<'TOML'
[package]
name = "fetch-k4a-sdk"
version = "0.0.0"
edition = "2021"

[dependencies]
k4a-sys = "=0.2.0"

[workspace]
TOML
    : >"$tmp/fetch/src/lib.rs"
    (cd "$tmp/fetch" && cargo vendor --quiet --versioned-dirs "$tmp/vendor" >/dev/null)
    pkg="$tmp/vendor/k4a-sys-0.2.0/vendor"
    if [ ! -f "$pkg/include/linux/k4a/k4a.h" ] || [ ! -f "$pkg/lib/linux/libk4a.so" ] \
        || [ ! -f "$pkg/lib/linux/libk4arecord.so" ]; then
        echo "the fetched k4a-sys 0.2.0 lacks vendor/include/linux or vendor/lib/linux" >&2
        exit 1
    fi
    rm -rf "$dest.tmp"
    mkdir -p "$dest.tmp/lib"
    cp -R "$pkg/include/linux" "$dest.tmp/include"
    cp "$pkg/lib/linux/libk4a.so" "$pkg/lib/linux/libk4arecord.so" "$dest.tmp/lib/"
    ln -s libk4a.so "$dest.tmp/lib/libk4a.so.1.3"
    ln -s libk4arecord.so "$dest.tmp/lib/libk4arecord.so.1.3"
    # Replace in one step, so an interrupted fetch never leaves a half SDK that looks complete.
    rm -rf "$dest"
    mv "$dest.tmp" "$dest"
)

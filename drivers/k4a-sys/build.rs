//! Generates run-time-loaded bindings to the Azure Kinect SDK's headers with bindgen.
//!
//! Headers are looked up in order: `$K4A_SDK_DIR/include`, the system install (pkg-config `k4a`,
//! then /usr/include and /usr/local/include), then the repository's `.deps/k4a-sdk/include`
//! (which `./scripts/test` and `./scripts/demo` fetch). Without headers the crate still builds,
//! with `cfg(k4a_headers_missing)`, and loading the SDK then says where the headers were sought.

use std::path::{Path, PathBuf};
use std::process::Command;

fn main() {
    println!("cargo:rerun-if-env-changed=K4A_SDK_DIR");
    println!("cargo:rerun-if-env-changed=PKG_CONFIG_PATH");
    println!("cargo:rerun-if-changed=wrapper.h");
    println!("cargo:rustc-check-cfg=cfg(k4a_headers_missing)");

    let manifest = PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").unwrap_or_default());
    // The repository's own copy, two levels above this crate (drivers/k4a-sys).
    let repo_sdk = manifest.join("../../.deps/k4a-sdk");
    let repo_sdk = repo_sdk.canonicalize().unwrap_or(repo_sdk);
    println!(
        "cargo:rustc-env=K4A_SYS_REPO_SDK_DIR={}",
        repo_sdk.display()
    );

    let mut candidates: Vec<PathBuf> = Vec::new();
    if let Some(dir) = std::env::var_os("K4A_SDK_DIR").filter(|d| !d.is_empty()) {
        candidates.push(PathBuf::from(dir).join("include"));
    }
    candidates.extend(pkg_config_include_dirs());
    candidates.push(PathBuf::from("/usr/include"));
    candidates.push(PathBuf::from("/usr/local/include"));
    candidates.push(repo_sdk.join("include"));

    let searched = candidates
        .iter()
        .map(|d| d.display().to_string())
        .collect::<Vec<_>>()
        .join(", ");
    println!("cargo:rustc-env=K4A_SYS_HEADER_SEARCH={searched}");

    let Some(include) = candidates.iter().find(|d| has_headers(d)) else {
        // Rerun once the set-up has fetched the SDK (a missing path makes cargo rerun every
        // build, which is cheap here: nothing is generated).
        println!(
            "cargo:rerun-if-changed={}",
            repo_sdk.join("include/k4a/k4a.h").display()
        );
        println!("cargo:rustc-cfg=k4a_headers_missing");
        println!("cargo:headers=missing");
        println!(
            "cargo:warning=Azure Kinect SDK headers not found (looked in {searched}); run ./scripts/test or set K4A_SDK_DIR"
        );
        return;
    };
    println!("cargo:rustc-env=K4A_SYS_HEADER_DIR={}", include.display());
    println!("cargo:headers={}", include.display());
    let out = PathBuf::from(std::env::var_os("OUT_DIR").unwrap_or_default()).join("bindings.rs");

    let bindings = bindgen::Builder::default()
        .header(manifest.join("wrapper.h").display().to_string())
        .clang_arg(format!("-I{}", include.display()))
        .parse_callbacks(Box::new(bindgen::CargoCallbacks::new()))
        .allowlist_function("k4a_.*")
        .allowlist_type("k4a_.*|_k4a_.*")
        .allowlist_var("K4A_.*")
        // Newtype enums: a value the library returns outside the declared set is not UB.
        .default_enum_style(bindgen::EnumVariation::NewType {
            is_bitfield: false,
            is_global: false,
        })
        .derive_default(true)
        .dynamic_library_name("K4aApi")
        // Each function is looked up on its own, so an older or partial SDK still loads.
        .dynamic_link_require_all(false)
        .generate();
    match bindings {
        Ok(b) => {
            if let Err(e) = b.write_to_file(&out) {
                panic!("writing {}: {e}", out.display());
            }
        }
        Err(e) => panic!(
            "bindgen failed on the Azure Kinect SDK headers in {}: {e} (bindgen needs libclang: apt-get install libclang-dev)",
            include.display()
        ),
    }
}

fn has_headers(dir: &Path) -> bool {
    [
        "k4a/k4a.h",
        "k4a/k4atypes.h",
        "k4arecord/record.h",
        "k4arecord/playback.h",
    ]
    .iter()
    .all(|h| dir.join(h).is_file())
}

fn pkg_config_include_dirs() -> Vec<PathBuf> {
    let Ok(out) = Command::new("pkg-config")
        .args(["--cflags-only-I", "k4a"])
        .output()
    else {
        return Vec::new();
    };
    if !out.status.success() {
        return Vec::new();
    }
    String::from_utf8_lossy(&out.stdout)
        .split_whitespace()
        .filter_map(|f| f.strip_prefix("-I"))
        .map(PathBuf::from)
        .collect()
}

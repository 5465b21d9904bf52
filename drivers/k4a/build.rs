//! Passes on holorig-k4a-sys's finding: built without the SDK's headers, this crate builds its
//! stand-ins that report the missing SDK (`cfg(k4a_headers_missing)`).

fn main() {
    println!("cargo:rustc-check-cfg=cfg(k4a_headers_missing)");
    println!("cargo:rerun-if-env-changed=DEP_K4A_HEADERS");
    if std::env::var("DEP_K4A_HEADERS").as_deref() == Ok("missing") {
        println!("cargo:rustc-cfg=k4a_headers_missing");
    }
}

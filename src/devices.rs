//! `holorig devices [--json]`: the Azure Kinects on USB, from `holorig-usb`.

/// Print the scan as text or JSON.
pub fn run(json: bool) -> anyhow::Result<()> {
    let report = holorig_usb::scan();
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", holorig_usb::render(&report));
    }
    Ok(())
}

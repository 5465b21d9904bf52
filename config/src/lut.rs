//! SLM look-up tables: the file format (256 grey levels, one per phase level in order).

use std::path::Path;

/// A LUT file: 256 grey levels (0-255), one per phase level in order, separated by white space
/// or commas; `#` starts a comment. The error names the file, line and entry.
pub fn read_lut(path: &Path) -> Result<[u8; 256], String> {
    let text = crate::read_bounded(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut lut = [0u8; 256];
    let mut n = 0usize;
    for (line_no, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("");
        for word in line
            .split(|c: char| c.is_whitespace() || c == ',')
            .filter(|w| !w.is_empty())
        {
            let v: u8 = word.parse().map_err(|_| {
                format!(
                    "{}:{}: entry {n} {word:?}: a grey level is an integer 0 to 255",
                    path.display(),
                    line_no + 1
                )
            })?;
            if n == 256 {
                return Err(format!(
                    "{}:{}: more than 256 entries",
                    path.display(),
                    line_no + 1
                ));
            }
            lut[n] = v;
            n += 1;
        }
    }
    if n != 256 {
        return Err(format!(
            "{}: {n} entries, a LUT has 256 (one per phase level)",
            path.display()
        ));
    }
    Ok(lut)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_lut_file_has_256_levels_with_comments_and_commas() {
        let dir = holorig_core::scratch::ScratchDir::new("lut").expect("scratch dir");
        let good = dir.join("good.lut");
        let levels: Vec<String> = (0..256).map(|i| (255 - i).to_string()).collect();
        std::fs::write(&good, format!("# inverted\n{}\n", levels.join(", "))).unwrap();
        let lut = read_lut(&good).unwrap();
        assert_eq!((lut[0], lut[255]), (255, 0));
        let bad = dir.join("bad.lut");
        std::fs::write(&bad, "1 2\n300\n").unwrap();
        let e = read_lut(&bad).unwrap_err();
        assert!(e.contains(":2: entry 2 \"300\""), "{e}");
        std::fs::write(&bad, format!("{} 7\n", levels.join(" "))).unwrap();
        assert!(read_lut(&bad).unwrap_err().contains("more than 256"));
        std::fs::write(&bad, "1 2 3\n").unwrap();
        assert!(read_lut(&bad).unwrap_err().contains("3 entries"));
    }
}

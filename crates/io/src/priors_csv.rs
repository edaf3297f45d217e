//! `priors.csv`: per-image priors in a table with a header row, columns in any order.
//!
//! | column | meaning |
//! |---|---|
//! | `name` | image file name (required) |
//! | `lat`, `lon`, `alt` | WGS84 degrees and metres (altitude used as the height of the frame) |
//! | `x`, `y`, `z` | or: local metres in the scene frame (east, north, up) |
//! | `rel_alt` | height of the camera above the ground / take-off point (m) |
//! | `yaw`, `pitch`, `roll` | degrees, DJI gimbal convention: yaw clockwise from north, pitch −90 = nadir, 0 = horizon |
//! | `fx`, `fy`, `cx`, `cy` | intrinsics in pixels of `width × height` (or of the image) |
//! | `width`, `height` | image size in pixels (lets `plan` work without the image files) |
//!
//! Empty cells mean "unknown". A cell that is not a number, or is NaN/inf, excludes that view
//! with the reason; a duplicate name refuses the file.

use crate::error::{IoError, Result};
use std::collections::BTreeMap;
use std::path::Path;

/// One row of `priors.csv`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PriorRow {
    /// 1-based line number in the file (for messages).
    pub line: usize,
    pub name: String,
    pub lat: Option<f64>,
    pub lon: Option<f64>,
    pub alt: Option<f64>,
    pub x: Option<f64>,
    pub y: Option<f64>,
    pub z: Option<f64>,
    pub rel_alt: Option<f64>,
    pub yaw: Option<f64>,
    pub pitch: Option<f64>,
    pub roll: Option<f64>,
    pub fx: Option<f64>,
    pub fy: Option<f64>,
    pub cx: Option<f64>,
    pub cy: Option<f64>,
    pub width: Option<f64>,
    pub height: Option<f64>,
    /// Why this row cannot be used (bad numbers); the view is then excluded.
    pub invalid: Option<String>,
}

/// The parsed file.
#[derive(Clone, Debug, Default)]
pub struct PriorsTable {
    pub rows: Vec<PriorRow>,
    /// Header columns that are not recognised (ignored; reported).
    pub ignored_columns: Vec<String>,
}

const COLUMNS: [&str; 17] = [
    "lat", "lon", "alt", "x", "y", "z", "rel_alt", "yaw", "pitch", "roll", "fx", "fy", "cx", "cy",
    "width", "height", "name",
];

/// Parse the text of a priors table.
pub fn parse_priors_csv(text: &str, path: &Path) -> Result<PriorsTable> {
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .flexible(false)
        .from_reader(text.as_bytes());
    let header = reader
        .headers()
        .map_err(|e| IoError::format(path, format!("cannot read the header row: {e}")))?
        .clone();
    let mut index: BTreeMap<String, usize> = BTreeMap::new();
    let mut ignored = Vec::new();
    for (i, h) in header.iter().enumerate() {
        let key = h.trim().trim_start_matches('\u{feff}').to_ascii_lowercase();
        if COLUMNS.contains(&key.as_str()) {
            if index.insert(key.clone(), i).is_some() {
                return Err(IoError::line(
                    path,
                    1,
                    format!("column `{key}` appears twice"),
                ));
            }
        } else {
            ignored.push(h.to_string());
        }
    }
    if !index.contains_key("name") {
        return Err(IoError::line(
            path,
            1,
            "no `name` column (expected a header such as `name,lat,lon,alt`)",
        ));
    }
    let geo = ["lat", "lon", "alt"].iter().all(|c| index.contains_key(*c));
    let local = ["x", "y", "z"].iter().all(|c| index.contains_key(*c));
    if geo && local {
        return Err(IoError::line(
            path,
            1,
            "both lat/lon/alt and x/y/z columns: give one kind of position",
        ));
    }
    let partial_geo = ["lat", "lon", "alt"].iter().any(|c| index.contains_key(*c)) && !geo;
    let partial_local = ["x", "y", "z"].iter().any(|c| index.contains_key(*c)) && !local;
    if partial_geo || partial_local {
        return Err(IoError::line(
            path,
            1,
            "position columns must be complete: lat, lon, alt or x, y, z",
        ));
    }
    let mut rows = Vec::new();
    let mut seen: BTreeMap<String, usize> = BTreeMap::new();
    for record in reader.records() {
        let record = record.map_err(|e| {
            let line = e.position().map(|p| p.line() as usize).unwrap_or(0);
            IoError::line(path, line, format!("malformed row: {e}"))
        })?;
        let line = record.position().map(|p| p.line() as usize).unwrap_or(0);
        if record.iter().all(|c| c.is_empty()) {
            continue;
        }
        let mut row = PriorRow {
            line,
            ..Default::default()
        };
        row.name = record.get(index["name"]).unwrap_or("").to_string();
        if row.name.is_empty() {
            return Err(IoError::line(path, line, "empty `name`"));
        }
        if let Some(first) = seen.insert(row.name.clone(), line) {
            return Err(IoError::line(
                path,
                line,
                format!("duplicate name {:?} (first on line {first})", row.name),
            ));
        }
        let mut problems = Vec::new();
        let mut number = |key: &str| -> Option<f64> {
            let cell = record.get(*index.get(key)?)?;
            if cell.is_empty() {
                return None;
            }
            match cell.parse::<f64>() {
                Ok(v) if v.is_finite() => Some(v),
                Ok(_) => {
                    problems.push(format!("`{key}` is not finite ({cell})"));
                    None
                }
                Err(_) => {
                    problems.push(format!("`{key}` is not a number ({cell:?})"));
                    None
                }
            }
        };
        row.lat = number("lat");
        row.lon = number("lon");
        row.alt = number("alt");
        row.x = number("x");
        row.y = number("y");
        row.z = number("z");
        row.rel_alt = number("rel_alt");
        row.yaw = number("yaw");
        row.pitch = number("pitch");
        row.roll = number("roll");
        row.fx = number("fx");
        row.fy = number("fy");
        row.cx = number("cx");
        row.cy = number("cy");
        row.width = number("width");
        row.height = number("height");
        if let (Some(lat), Some(lon)) = (row.lat, row.lon) {
            if lat.abs() > 90.0 || lon.abs() > 180.0 {
                problems.push(format!("lat/lon ({lat}, {lon}) out of range"));
            }
        }
        for (key, v) in [("width", row.width), ("height", row.height)] {
            if let Some(v) = v {
                if v < 1.0 || v.fract() != 0.0 || v > u32::MAX as f64 {
                    problems.push(format!("`{key}` must be a positive integer ({v})"));
                }
            }
        }
        if !problems.is_empty() {
            row.invalid = Some(format!(
                "{} line {line}: {}",
                path.display(),
                problems.join("; ")
            ));
        }
        rows.push(row);
    }
    Ok(PriorsTable {
        rows,
        ignored_columns: ignored,
    })
}

/// Read and parse `priors.csv`.
pub fn read_priors_csv(path: &Path) -> Result<PriorsTable> {
    let text = std::fs::read_to_string(path).map_err(|e| IoError::io(path, e))?;
    parse_priors_csv(&text, path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn any_column_order_and_empty_cells() {
        let t =
            "alt,name,lon,lat,yaw,extra\n100.5,a.jpg,7.6,45.0,12,foo\n101,b.jpg,7.61,45.01,,bar\n";
        let p = parse_priors_csv(t, Path::new("priors.csv")).unwrap();
        assert_eq!(p.rows.len(), 2);
        assert_eq!(p.rows[0].lat, Some(45.0));
        assert_eq!(p.rows[0].alt, Some(100.5));
        assert_eq!(p.rows[1].yaw, None);
        assert_eq!(p.ignored_columns, vec!["extra"]);
        assert_eq!(p.rows[1].line, 3);
    }

    #[test]
    fn bad_values_exclude_the_row_and_duplicates_refuse_the_file() {
        let t = "name,x,y,z\na.jpg,1,2,NaN\nb.jpg,1,abc,3\nc.jpg,1,2,3\n";
        let p = parse_priors_csv(t, Path::new("p.csv")).unwrap();
        assert!(p.rows[0]
            .invalid
            .as_ref()
            .unwrap()
            .contains("line 2: `z` is not finite"));
        assert!(p.rows[1].invalid.as_ref().unwrap().contains("not a number"));
        assert!(p.rows[2].invalid.is_none());
        let dup = "name,x,y,z\na.jpg,1,2,3\na.jpg,1,2,3\n";
        let err = parse_priors_csv(dup, Path::new("p.csv"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("duplicate name")
                && err.contains("line 3")
                && err.contains("first on line 2"),
            "{err}"
        );
        assert!(parse_priors_csv("lat,lon,alt\n1,2,3\n", Path::new("p.csv")).is_err());
        assert!(parse_priors_csv("name,lat,lon\na,1,2\n", Path::new("p.csv")).is_err());
        assert!(parse_priors_csv("name,x,y,z\na,1,2\n", Path::new("p.csv")).is_err());
    }
}

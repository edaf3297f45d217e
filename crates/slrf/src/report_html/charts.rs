//! Inline SVG charts for the report page (no scripts, no external files).

use super::page::escape;
use std::fmt::Write;

/// Horizontal bars, one per (label, value), scaled to the largest; values printed with `unit`.
pub fn bars(rows: &[(String, f64)], unit: &str) -> String {
    let (width, row_h, label_w) = (720.0, 22.0, 190.0);
    let max = rows.iter().map(|r| r.1).fold(0.0, f64::max).max(1e-9);
    let height = row_h * rows.len() as f64 + 8.0;
    let mut s = format!(
        "<svg width=\"{width}\" height=\"{height}\" \
         role=\"img\">"
    );
    for (i, (label, v)) in rows.iter().enumerate() {
        let y = 4.0 + row_h * i as f64;
        let w = (width - label_w - 90.0) * v / max;
        let _ = write!(
            s,
            "<text x=\"{}\" y=\"{}\" text-anchor=\"end\" class=\"lbl\">{}</text>\
             <rect x=\"{label_w}\" y=\"{}\" width=\"{w:.1}\" height=\"{}\" class=\"bar\"/>\
             <text x=\"{:.1}\" y=\"{}\" class=\"val\">{v:.1} {unit}</text>",
            label_w - 8.0,
            y + 15.0,
            escape(label),
            y + 3.0,
            row_h - 6.0,
            label_w + w + 6.0,
            y + 15.0,
        );
    }
    s.push_str("</svg>");
    s
}

/// A scatter of (x, y) offsets in metres, coloured by a third value `c` on a diverging scale
/// (blue negative, red positive, saturating at ±`c_max`), with axes through zero and a circle
/// at radius `ring` (e.g. the RMSE).
pub fn offsets(points: &[(f64, f64, f64)], c_max: f64, ring: f64) -> String {
    let size = 420.0;
    let half = size / 2.0;
    let reach = points
        .iter()
        .map(|p| p.0.abs().max(p.1.abs()))
        .fold(ring, f64::max)
        .max(1e-6)
        * 1.1;
    let px = |v: f64| half + v / reach * (half - 20.0);
    let py = |v: f64| half - v / reach * (half - 20.0);
    let mut s = format!(
        "<svg width=\"{size}\" height=\"{size}\" \
         role=\"img\"><rect width=\"{size}\" height=\"{size}\" class=\"plot\"/>\
         <line x1=\"20\" y1=\"{half}\" x2=\"{}\" y2=\"{half}\" class=\"axis\"/>\
         <line x1=\"{half}\" y1=\"20\" x2=\"{half}\" y2=\"{}\" class=\"axis\"/>\
         <circle cx=\"{half}\" cy=\"{half}\" r=\"{:.1}\" class=\"ring\"/>",
        size - 20.0,
        size - 20.0,
        ring / reach * (half - 20.0),
    );
    for &(x, y, c) in points {
        let t = (c / c_max.max(1e-9)).clamp(-1.0, 1.0);
        let (r, g, b) = if t >= 0.0 {
            (200.0, 200.0 * (1.0 - t), 200.0 * (1.0 - t))
        } else {
            (200.0 * (1.0 + t), 200.0 * (1.0 + t), 200.0)
        };
        let _ = write!(
            s,
            "<circle cx=\"{:.1}\" cy=\"{:.1}\" r=\"2.5\" fill=\"rgb({:.0},{:.0},{:.0})\"/>",
            px(x),
            py(y),
            r,
            g,
            b
        );
    }
    let _ = write!(
        s,
        "<text x=\"{}\" y=\"{}\" text-anchor=\"end\" class=\"lbl\">east +{reach:.2} m</text>\
         <text x=\"{}\" y=\"14\" class=\"lbl\">north +{reach:.2} m</text></svg>",
        size - 22.0,
        half - 6.0,
        half + 6.0
    );
    s
}

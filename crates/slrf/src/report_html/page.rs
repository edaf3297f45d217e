//! The HTML of the report: sections, tables, embedded pictures. One self-contained file:
//! styles inline, pictures as data URIs, no scripts.

use base64::Engine;
use std::fmt::Write;

/// Text made safe for HTML content and attribute values.
pub fn escape(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

/// A PNG as an `<img>` with alternative text.
pub fn png(bytes: &[u8], alt: &str, class: &str) -> String {
    format!(
        "<img class=\"{class}\" alt=\"{}\" src=\"data:image/png;base64,{}\">",
        escape(alt),
        base64::engine::general_purpose::STANDARD.encode(bytes)
    )
}

/// A table: header cells, then rows of cells (already HTML).
pub fn table(header: &[&str], rows: impl IntoIterator<Item = Vec<String>>) -> String {
    let mut s = String::from("<table><thead><tr>");
    for h in header {
        let _ = write!(s, "<th>{}</th>", escape(h));
    }
    s.push_str("</tr></thead><tbody>");
    for row in rows {
        s.push_str("<tr>");
        for cell in row {
            let _ = write!(s, "<td>{cell}</td>");
        }
        s.push_str("</tr>");
    }
    s.push_str("</tbody></table>");
    s
}

/// Key–value pairs as a two-column table.
pub fn facts(rows: &[(&str, String)]) -> String {
    table(
        &["", ""],
        rows.iter().map(|(k, v)| vec![escape(k), escape(v)]),
    )
}

pub const STYLE: &str = "body{font:14px/1.45 system-ui,sans-serif;margin:24px auto;\
max-width:1180px;color:#222;padding:0 16px}h1{font-size:24px;margin:0 0 4px}\
h2{font-size:18px;margin:28px 0 8px;border-bottom:1px solid #ddd;padding-bottom:4px}\
.sub{color:#666;margin:0 0 16px}.cards{display:flex;flex-wrap:wrap;gap:10px}\
.card{border:1px solid #ddd;border-radius:6px;padding:8px 12px;min-width:120px}\
.card b{display:block;font-size:20px}.card span{color:#666;font-size:12px}\
table{border-collapse:collapse;margin:6px 0}td,th{border:1px solid #e2e2e2;\
padding:3px 8px;text-align:left;vertical-align:top}th{background:#f5f5f5}\
thead tr th:empty{display:none}.maps{display:flex;flex-wrap:wrap;gap:16px}\
.maps figure{margin:0}.map{max-width:560px;max-height:560px;border:1px solid #ccc;\
image-rendering:auto}.plan{max-width:760px;width:100%;border:1px solid #ccc}\
figcaption{color:#555;font-size:12px;max-width:560px}\
.bar{fill:#4a7fb5}.lbl{font-size:12px;fill:#333}.val{font-size:12px;fill:#555}\
.plot{fill:#fafafa;stroke:#ccc}.axis{stroke:#bbb}.ring{fill:none;stroke:#888;\
stroke-dasharray:4 3}.warn{color:#a33}.note{color:#555}\
.grid{display:grid;grid-template-columns:repeat(auto-fill,minmax(260px,1fr));gap:2px 16px}\
.grid div{border-bottom:1px solid #eee;padding:2px 0;display:flex;justify-content:space-between}\
.grid span{color:#555}";

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_is_escaped_and_tables_hold_their_cells() {
        assert_eq!(
            escape("<a href=\"x\">&'"),
            "&lt;a href=&quot;x&quot;&gt;&amp;&#39;"
        );
        let t = table(&["a", "b<"], [vec!["1".into(), "2".into()]]);
        assert_eq!(
            t,
            "<table><thead><tr><th>a</th><th>b&lt;</th></tr></thead><tbody><tr><td>1</td>\
             <td>2</td></tr></tbody></table>"
        );
        assert!(png(&[1, 2, 3], "x", "c").contains("src=\"data:image/png;base64,AQID\""));
    }
}

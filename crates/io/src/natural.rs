//! Natural ordering of file names: digit runs compare by value, so `frame2 < frame10`.

use std::cmp::Ordering;

/// Compare two names naturally (case-sensitive for letters, numeric for digit runs; on equal
/// value a shorter digit run — fewer leading zeros — comes first; full ties fall back to a byte
/// comparison so the order is total).
pub fn natural_cmp(a: &str, b: &str) -> Ordering {
    let (ab, bb) = (a.as_bytes(), b.as_bytes());
    let (mut i, mut j) = (0, 0);
    while i < ab.len() && j < bb.len() {
        if ab[i].is_ascii_digit() && bb[j].is_ascii_digit() {
            let si = i;
            while i < ab.len() && ab[i].is_ascii_digit() {
                i += 1;
            }
            let sj = j;
            while j < bb.len() && bb[j].is_ascii_digit() {
                j += 1;
            }
            let da = trim_zeros(&ab[si..i]);
            let db = trim_zeros(&bb[sj..j]);
            let ord = da
                .len()
                .cmp(&db.len())
                .then_with(|| da.cmp(db))
                .then_with(|| (i - si).cmp(&(j - sj)));
            if ord != Ordering::Equal {
                return ord;
            }
        } else {
            if ab[i] != bb[j] {
                return ab[i].cmp(&bb[j]);
            }
            i += 1;
            j += 1;
        }
    }
    (ab.len() - i).cmp(&(bb.len() - j)).then_with(|| a.cmp(b))
}

fn trim_zeros(s: &[u8]) -> &[u8] {
    let k = s.iter().position(|&c| c != b'0').unwrap_or(s.len());
    &s[k..]
}

/// File stem: the name without its last extension (`00012.png` → `00012`).
pub fn stem(name: &str) -> &str {
    match name.rfind('.') {
        Some(k) if k > 0 => &name[..k],
        _ => name,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn orders_numbers_by_value() {
        let mut v = vec![
            "frame10.jpg",
            "frame2.jpg",
            "frame1.jpg",
            "frame02.jpg",
            "a.jpg",
        ];
        v.sort_by(|a, b| natural_cmp(a, b));
        assert_eq!(
            v,
            [
                "a.jpg",
                "frame1.jpg",
                "frame2.jpg",
                "frame02.jpg",
                "frame10.jpg"
            ]
        );
        assert_eq!(
            natural_cmp("DJI_0300.JPG", "DJI_0020.JPG"),
            Ordering::Greater
        );
        assert_eq!(stem("00012.png"), "00012");
        assert_eq!(stem(".hidden"), ".hidden");
        assert_eq!(stem("a.b.c"), "a.b");
    }
}

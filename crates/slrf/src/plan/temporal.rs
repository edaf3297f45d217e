//! The temporal partition (ablation baseline, `--pipeline temporal`): windows of M views in
//! acquisition order overlapping by ⌈ratio·M⌉; the first views of each window (shared with the
//! previous one) are its seam views, the rest its core.

/// A window: core and seam view positions (into the acquisition-ordered list).
#[derive(Clone, Debug, PartialEq)]
pub struct Window {
    pub core: Vec<usize>,
    pub seam: Vec<usize>,
}

/// Windows over `n` views.
pub fn temporal_windows(n: usize, max_views: usize, overlap_ratio: f64) -> Vec<Window> {
    let m = max_views.max(2);
    let overlap = ((overlap_ratio * m as f64).ceil() as usize).min(m - 1);
    let step = m - overlap;
    let mut out = Vec::new();
    let mut start = 0usize;
    loop {
        let end = (start + m).min(n);
        let first_core = if start == 0 { 0 } else { start + overlap };
        if first_core >= end {
            break;
        }
        out.push(Window {
            core: (first_core..end).collect(),
            seam: (start..first_core).collect(),
        });
        if end == n {
            break;
        }
        start += step;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_cover_every_view_once_as_core() {
        for n in [1, 5, 30, 31, 100, 257] {
            let w = temporal_windows(n, 30, 0.25);
            let mut seen = vec![0; n];
            for win in &w {
                assert!(win.core.len() + win.seam.len() <= 30);
                for &c in &win.core {
                    seen[c] += 1;
                }
            }
            assert!(seen.iter().all(|&s| s == 1), "n = {n}");
        }
        let w = temporal_windows(100, 30, 0.25);
        assert_eq!(w[1].seam, (22..30).collect::<Vec<_>>());
        assert_eq!(w[1].core[0], 30);
    }
}

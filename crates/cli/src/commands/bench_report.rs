//! The tables the benchmarks print: mean ± sd cells over seeds, markdown tables, and the
//! closing lines (total time; the copy written to `--out`).

use anyhow::{Context, Result};
use geoff3d_core::stats::mean;
use std::path::PathBuf;
use std::time::Instant;

/// `mean ± sd` (sample standard deviation) of the finite values, "—" when there are none.
pub fn cell(values: &[f64]) -> String {
    let finite: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
    match mean(&finite) {
        None => "—".into(),
        Some(m) => {
            let sd = if finite.len() > 1 {
                (finite.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (finite.len() - 1) as f64)
                    .sqrt()
            } else {
                0.0
            };
            format!("{m:.3} ± {sd:.3}")
        }
    }
}

/// A markdown table: `first` heads the label column; one row per label, one `mean ± sd` column per metric (values over seeds;
/// NaN where a run did not give the metric).
pub fn table(first: &str, columns: &[&str], rows: &[(String, Vec<Vec<f64>>)]) -> String {
    let mut text = format!("| {first} |");
    for c in columns {
        text.push_str(&format!(" {c} |"));
    }
    text.push_str("\n|---|");
    text.push_str(&"---:|".repeat(columns.len()));
    text.push('\n');
    for (label, per_column) in rows {
        text.push_str(&format!("| {label} |"));
        for values in per_column {
            text.push_str(&format!(" {} |", cell(values)));
        }
        text.push('\n');
    }
    text
}

/// Appends the total time since `started`, prints `text` and writes it to `out` if given.
pub fn finish(mut text: String, started: Instant, out: &Option<PathBuf>) -> Result<()> {
    text.push_str(&format!(
        "total time {:.0} s\n",
        started.elapsed().as_secs_f64()
    ));
    print!("{text}");
    if let Some(out) = out {
        std::fs::write(out, &text).with_context(|| format!("writing {}", out.display()))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_has_a_cell_per_metric_and_row() {
        let t = table(
            "variant",
            &["CD (m)", "ATE (m)"],
            &[(
                "a".into(),
                vec![vec![1.0, 2.0, 3.0], vec![f64::NAN, 4.0, 4.0]],
            )],
        );
        assert_eq!(
            t,
            "| variant | CD (m) | ATE (m) |\n|---|---:|---:|\n| a | 2.000 ± 1.000 | 4.000 ± 0.000 |\n"
        );
        assert_eq!(cell(&[f64::NAN]), "—");
    }
}

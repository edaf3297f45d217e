//! `report.html`: one self-contained page per run for the person who flew the survey — the
//! plan, the chunks, the stage timings, what was excluded and why, the evaluation metrics when
//! the scene has ground truth, previews of the DSM and the orthophoto, and how far the cameras
//! moved from their GNSS priors.
//!
//! The page is made from the run's files (report.json, plan.json, cameras.json, metrics.json,
//! dsm.tif, orthophoto.tif) and the scene's priors, so `geoff3d export report` and `geoff3d
//! eval` remake it after the run; the same files give the same page.

mod charts;
pub mod page;
mod preview;
pub mod residuals;

use crate::error::SlrfError;
use crate::plan::Plan;
use crate::run::report::RunReport;
use geoff3d_io::cameras_json::read_cameras_json;
use geoff3d_io::Scene;
use page::{escape, facts, png, table};
use std::fmt::Write;
use std::path::{Path, PathBuf};

pub const REPORT_HTML: &str = "report.html";

/// Longest side of the map previews (pixels); the COG overview closest below is used.
const PREVIEW_SIDE: usize = 1024;
/// Rows of the chunk table; a survey of 100k views has thousands of chunks.
const MAX_CHUNK_ROWS: usize = 2000;
/// Cameras drawn in the residual plot (an even subsample beyond).
const MAX_RESIDUAL_DOTS: usize = 5000;
/// The largest residuals listed by name.
const WORST_LISTED: usize = 10;

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, SlrfError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| SlrfError::Run(format!("{}: {e}", path.display())))?;
    serde_json::from_str(&text).map_err(|e| SlrfError::Run(format!("{}: {e}", path.display())))
}

/// Writes RUN_DIR/report.html from the run's files; `scene` gives the priors (else the scene
/// recorded in report.json is loaded; without it the residual section says why it is empty).
pub fn write_report_html(run_dir: &Path, scene: Option<&Scene>) -> Result<PathBuf, SlrfError> {
    let report: RunReport = read_json(&run_dir.join("report.json"))?;
    let loaded;
    let scene = match scene {
        Some(s) => Ok(s),
        None => match report.extra.get("scene").and_then(|s| s["path"].as_str()) {
            Some(p) => match geoff3d_io::load_scene(Path::new(p)) {
                Ok(s) => {
                    loaded = s;
                    Ok(&loaded)
                }
                Err(e) => Err(format!("the scene could not be loaded: {e}")),
            },
            None => Err("report.json records no scene path".to_string()),
        },
    };
    let html = page_html(run_dir, &report, scene)?;
    let path = run_dir.join(REPORT_HTML);
    geoff3d_io::atomic::write_atomic(&path, html.as_bytes())?;
    Ok(path)
}

fn section(s: &mut String, title: &str, body: &str) {
    let _ = write!(s, "<h2>{}</h2>{body}", escape(title));
}

fn page_html(
    run_dir: &Path,
    r: &RunReport,
    scene: Result<&Scene, String>,
) -> Result<String, SlrfError> {
    let mut s = format!(
        "<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\">\
         <title>geoff3d report</title><style>{}</style></head><body>",
        page::STYLE
    );
    let simulated = r.predictor.starts_with("simulated");
    let _ = write!(
        s,
        "<h1>Reconstruction report</h1><p class=\"sub\">{} · predictor <b>{}</b>{} · pipeline \
         {:?} · seed {}{}</p>",
        escape(&r.generator),
        escape(&r.predictor),
        if simulated {
            " (a simulation from the scene's ground truth, not a network)"
        } else {
            ""
        },
        r.pipeline,
        r.seed,
        match r.frame.origin() {
            Some(o) => format!(" · origin {:.7}°, {:.7}°, {:.2} m", o.lat, o.lon, o.h),
            None => " · local frame (no geodetic origin)".into(),
        }
    );
    s.push_str(&summary_cards(r));
    match std::fs::read_to_string(run_dir.join("plan.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<Plan>(&t).ok())
    {
        Some(plan) => {
            let picture = crate::plan::plot::render_plan(&plan, 1100).png_bytes();
            section(
                &mut s,
                "Plan",
                &format!(
                    "{}<p class=\"note\">Footprints and camera centres coloured by the chunk \
                     they are core in; numbers: inference order (centre-out).</p>",
                    png(&picture, "chunk plan", "plan")
                ),
            );
        }
        None => section(
            &mut s,
            "Plan",
            "<p class=\"warn\">plan.json not readable.</p>",
        ),
    }
    section(&mut s, "Maps", &maps(run_dir, r));
    section(
        &mut s,
        "Camera positions against the priors",
        &priors(run_dir, scene),
    );
    section(&mut s, "Accuracy against ground truth", &metrics(run_dir));
    section(&mut s, "Stage timings", &timings(r));
    section(&mut s, "Chunks", &chunks(r));
    section(&mut s, "Exclusions, failures and notes", &exclusions(r));
    let files = r
        .outputs
        .files
        .iter()
        .map(|f| escape(f))
        .collect::<Vec<_>>();
    section(&mut s, "Files", &format!("<p>{}</p>", files.join(" · ")));
    s.push_str("</body></html>\n");
    Ok(s)
}

fn summary_cards(r: &RunReport) -> String {
    let c = &r.counts;
    let t = &r.timings_s;
    let mut cards = vec![
        (
            format!("{}", c.views_used),
            format!("views used ({} excluded)", c.views_excluded),
        ),
        (
            format!("{}", c.chunks),
            format!(
                "chunks ({} predicted, {} resumed, {} failed)",
                c.chunks_predicted, c.chunks_resumed, c.chunks_failed
            ),
        ),
        (format!("{}", c.cameras_written), "cameras written".into()),
        (
            format!("{}", c.points),
            format!("fused points (voxel {:.3} m)", r.voxel_m),
        ),
        (format!("{:.1} s", t.run_total), "run time".into()),
    ];
    if let Some(b) = r.peak_rss_bytes {
        cards.push((
            format!("{:.2} GiB", b as f64 / (1u64 << 30) as f64),
            "peak memory (RSS)".into(),
        ));
    }
    let mut s = String::from("<div class=\"cards\">");
    for (value, label) in cards {
        let _ = write!(
            s,
            "<div class=\"card\"><b>{}</b><span>{}</span></div>",
            escape(&value),
            escape(&label)
        );
    }
    s.push_str("</div>");
    s
}

fn maps(run_dir: &Path, r: &RunReport) -> String {
    let mut figures = String::new();
    if let Some(d) = &r.outputs.dsm {
        let picture = geoff3d_io::cog::read_geotiff_preview(&run_dir.join(&d.file), PREVIEW_SIDE)
            .ok()
            .and_then(|raster| {
                let cell = d.resolution_m * d.width as f64 / raster.width as f64;
                preview::dsm_relief(&raster, cell)
            });
        if let Some((canvas, [lo, hi])) = picture {
            let caption = format!(
                "DSM ({}): {} × {} cells of {} m, EPSG:{}{}; colours {lo:.1}–{hi:.1} m (2nd–98th \
                 percentile), shaded from the north-west. Heights: {}.",
                escape(&d.file),
                d.width,
                d.height,
                d.resolution_m,
                d.epsg,
                d.vertical_epsg
                    .map_or(String::new(), |v| format!(" + EPSG:{v}")),
                escape(&d.heights)
            );
            figures.push_str(&figure(&canvas, "DSM preview", &caption));
        }
    }
    if let Some(o) = &r.outputs.ortho {
        let picture = geoff3d_io::cog::read_geotiff_preview(&run_dir.join(&o.file), PREVIEW_SIDE)
            .ok()
            .and_then(|raster| preview::ortho_picture(&raster));
        if let Some(canvas) = picture {
            let caption = format!(
                "True orthophoto ({}): {} × {} cells of {} m from {} views; {} cells coloured, {} \
                 blended across views, {} hidden from every view.",
                escape(&o.file),
                o.width,
                o.height,
                o.resolution_m,
                o.views,
                o.counts.cells_coloured,
                o.counts.cells_blended,
                o.counts.cells_all_hidden
            );
            figures.push_str(&figure(&canvas, "orthophoto preview", &caption));
        }
    }
    let mut s = if figures.is_empty() {
        "<p class=\"note\">No maps in this run (local frame, --no-rasters, or not made).</p>"
            .to_string()
    } else {
        format!("<div class=\"maps\">{figures}</div>")
    };
    if let Some(c) = &r.outputs.copc {
        let _ = write!(
            s,
            "<p>{}: {} points in {} octree nodes, levels 0–{}, root spacing {:.3} m \
             (COPC 1.0, EPSG:{}).</p>",
            escape(&c.file),
            c.points,
            c.nodes,
            c.deepest_level,
            c.root_spacing_m,
            c.epsg
        );
    }
    s
}

/// A map preview with its caption (already HTML).
fn figure(canvas: &geoff3d_io::raster::Canvas, alt: &str, caption: &str) -> String {
    format!(
        "<figure>{}<figcaption>{caption}</figcaption></figure>",
        png(&canvas.png_bytes(), alt, "map")
    )
}

fn priors(run_dir: &Path, scene: Result<&Scene, String>) -> String {
    let scene = match scene {
        Ok(s) => s,
        Err(why) => return format!("<p class=\"warn\">No residuals: {}.</p>", escape(&why)),
    };
    let cameras = match read_cameras_json(&run_dir.join("cameras.json")) {
        Ok(c) => c,
        Err(e) => {
            return format!(
                "<p class=\"warn\">No residuals: {}.</p>",
                escape(&e.to_string())
            )
        }
    };
    let res = residuals::residuals(&cameras, scene);
    let Some(st) = residuals::stats(&res) else {
        return "<p class=\"note\">No written camera has a position prior.</p>".into();
    };
    let stride = res.len().div_ceil(MAX_RESIDUAL_DOTS).max(1);
    let dots: Vec<_> = res
        .iter()
        .step_by(stride)
        .map(|r| (r.east, r.north, r.up))
        .collect();
    let up_scale = res.iter().map(|r| r.up.abs()).fold(0.0, f64::max);
    let mut worst: Vec<_> = res.iter().collect();
    worst.sort_by(|a, b| {
        b.horizontal()
            .total_cmp(&a.horizontal())
            .then(a.name.cmp(&b.name))
    });
    let worst_rows = worst.iter().take(WORST_LISTED).map(|r| {
        vec![
            escape(&r.name),
            format!("{:.3}", r.east),
            format!("{:.3}", r.north),
            format!("{:.3}", r.up),
            format!("{:.3}", r.horizontal()),
        ]
    });
    format!(
        "<p class=\"note\">Written camera centre minus the view's position prior (scene frame: \
         east, north, up; metres). Systematic offsets point at the priors (e.g. a GNSS \
         antenna offset or a datum); single outliers at a view.</p>\
         <div class=\"maps\"><figure>{}<figcaption>Horizontal offsets of {} cameras{}; colour: \
         vertical offset (blue down, red up, ±{:.2} m); dashed: horizontal RMSE.\
         </figcaption></figure><div>{}<h3>Largest horizontal offsets</h3>{}</div></div>",
        charts::offsets(&dots, up_scale, st.rmse_horizontal),
        dots.len(),
        if stride > 1 {
            format!(" (every {stride}th of {})", res.len())
        } else {
            String::new()
        },
        up_scale,
        facts(&[
            ("cameras with a prior", st.count.to_string()),
            ("horizontal RMSE", format!("{:.3} m", st.rmse_horizontal)),
            (
                "horizontal median",
                format!("{:.3} m", st.median_horizontal)
            ),
            ("horizontal max", format!("{:.3} m", st.max_horizontal)),
            ("vertical RMSE", format!("{:.3} m", st.rmse_up)),
            ("vertical mean", format!("{:+.3} m", st.mean_up)),
        ]),
        table(
            &["view", "east (m)", "north (m)", "up (m)", "horizontal (m)"],
            worst_rows
        )
    )
}

fn metrics(run_dir: &Path) -> String {
    let Ok(text) = std::fs::read_to_string(run_dir.join("metrics.json")) else {
        return "<p class=\"note\">No metrics.json: the scene has no ground truth, or \
                `geoff3d eval` has not been run on this output.</p>"
            .into();
    };
    let Ok(serde_json::Value::Object(m)) = serde_json::from_str::<serde_json::Value>(&text) else {
        return "<p class=\"warn\">metrics.json is not a JSON object.</p>".into();
    };
    let mut cells = String::new();
    for (k, v) in &m {
        let v = match v {
            serde_json::Value::Number(n) => n.as_f64().map(|x| format!("{x:.4}")),
            serde_json::Value::String(t) => Some(t.clone()),
            serde_json::Value::Bool(b) => Some(b.to_string()),
            _ => None,
        };
        if let Some(v) = v {
            let _ = write!(
                cells,
                "<div><span>{}</span> <b>{}</b></div>",
                escape(k),
                escape(&v)
            );
        }
    }
    format!(
        "<p class=\"note\">From metrics.json (SPEC-EVAL: distances in metres after the stated \
         alignment).</p><div class=\"grid\">{cells}</div>"
    )
}

fn timings(r: &RunReport) -> String {
    let t = &r.timings_s;
    let mut rows: Vec<(String, f64)> = t.before.clone();
    rows.extend([
        ("inference (chunk loop)".to_string(), t.inference),
        ("· predictor calls".to_string(), t.predictor),
        ("· chunk artifact I/O".to_string(), t.chunk_io),
        ("alignment".to_string(), t.alignment),
        ("fusion".to_string(), t.fusion),
        ("export".to_string(), t.export),
        ("COPC".to_string(), t.copc),
        ("DSM".to_string(), t.dsm),
        ("orthophoto".to_string(), t.orthophoto),
    ]);
    format!(
        "{}<p class=\"note\">Total inside reconstruct: {:.1} s.</p>",
        charts::bars(&rows, "s"),
        t.run_total
    )
}

fn chunks(r: &RunReport) -> String {
    let rows = r.chunks.iter().take(MAX_CHUNK_ROWS).map(|c| {
        let leaf = c.leaf.as_ref();
        vec![
            c.id.to_string(),
            escape(&c.key),
            escape(&format!("{:?}", c.status)),
            c.views.to_string(),
            c.depth_priors.to_string(),
            leaf.map_or("–".into(), |l| format!("{:.4}", l.scale)),
            leaf.map_or("–".into(), |l| format!("{:.3}", l.yaw_deg)),
            leaf.map_or("–".into(), |l| format!("{:.3}", l.tilt_deg)),
            leaf.map_or("–".into(), |l| l.n_correspondences.to_string()),
            escape(c.error.as_deref().unwrap_or("")),
        ]
    });
    let mut s = table(
        &[
            "id",
            "key",
            "status",
            "views",
            "depth priors",
            "leaf scale",
            "yaw (°)",
            "tilt (°)",
            "correspondences",
            "error",
        ],
        rows,
    );
    if r.chunks.len() > MAX_CHUNK_ROWS {
        let _ = write!(
            s,
            "<p class=\"note\">First {MAX_CHUNK_ROWS} of {} chunks; all are in report.json.</p>",
            r.chunks.len()
        );
    }
    s
}

fn exclusions(r: &RunReport) -> String {
    let mut s = String::new();
    if r.excluded_views.is_empty() {
        s.push_str("<p>No view was excluded.</p>");
    } else {
        s.push_str(&table(
            &["excluded view", "reason"],
            r.excluded_views
                .iter()
                .map(|e| vec![escape(&e.name), escape(&e.reason)]),
        ));
    }
    if !r.failed_chunks.is_empty() {
        s.push_str(&table(
            &["failed chunk", "key", "error"],
            r.failed_chunks.iter().map(|c| {
                vec![
                    c.id.to_string(),
                    escape(&c.key),
                    escape(c.error.as_deref().unwrap_or("")),
                ]
            }),
        ));
    }
    for n in &r.notes {
        let _ = write!(s, "<p class=\"note\">note: {}</p>", escape(n));
    }
    s
}

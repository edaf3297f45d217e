//! Scene import on the bundled real DJI survey, checked against exiftool's readings
//! (fixture made by scripts/make_exiftool_fixture.sh), and on JPEGs with odd layouts made
//! here by splicing the real metadata segments into small images.

use geoff3d_core::rotation::rotation_angle_between;
use geoff3d_core::{EnuFrame, Geodetic, Vec3};
use geoff3d_io::image_meta::read_jpeg_meta;
use geoff3d_io::scene::{Frame, IntrinsicsSource, SceneKind};
use geoff3d_io::{load_scene, natural::stem};
use std::path::{Path, PathBuf};

fn mirafiori() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/mirafiori")
}

fn exiftool_fixture() -> Vec<serde_json::Value> {
    let text = include_str!("fixtures/mirafiori_exiftool.json");
    serde_json::from_str(text).unwrap()
}

fn num(v: &serde_json::Value) -> f64 {
    match v {
        serde_json::Value::Number(n) => n.as_f64().unwrap(),
        serde_json::Value::String(s) => s.trim_start_matches('+').parse().unwrap(),
        other => panic!("not a number: {other}"),
    }
}

#[test]
fn mirafiori_metadata_matches_exiftool() {
    for rec in exiftool_fixture() {
        let name = rec["FileName"].as_str().unwrap();
        let meta = read_jpeg_meta(&mirafiori().join("images").join(name)).unwrap();
        assert_eq!(
            (meta.width as f64, meta.height as f64),
            (num(&rec["ImageWidth"]), num(&rec["ImageHeight"])),
            "{name}"
        );
        let pos = meta.position.unwrap();
        assert!((pos.lat - num(&rec["GPSLatitude"])).abs() < 1e-9, "{name}");
        assert!((pos.lon - num(&rec["GPSLongitude"])).abs() < 1e-9, "{name}");
        assert!((pos.h - num(&rec["GPSAltitude"])).abs() < 1e-6, "{name}");
        assert!((meta.height_above_ground.unwrap() - num(&rec["RelativeAltitude"])).abs() < 1e-9);
        let (k, src) = meta.intrinsics.unwrap();
        assert_eq!(src, IntrinsicsSource::XmpCalibration);
        assert!((k.fx - num(&rec["CalibratedFocalLength"])).abs() < 1e-6);
        assert!((k.cx - num(&rec["CalibratedOpticalCenterX"])).abs() < 1e-6);
        assert!((k.cy - num(&rec["CalibratedOpticalCenterY"])).abs() < 1e-6);
        let want = geoff3d_core::rotation::c2w_from_yaw_pitch_roll_deg(
            num(&rec["GimbalYawDegree"]),
            num(&rec["GimbalPitchDegree"]),
            num(&rec["GimbalRollDegree"]),
        );
        let (r, _) = meta.rotation.unwrap();
        assert!(rotation_angle_between(&r, &want) < 1e-12);
        assert_eq!(
            meta.capture_time.as_deref(),
            rec["DateTimeOriginal"].as_str()
        );
    }
}

fn check_mirafiori_scene(path: &Path) {
    let scene = load_scene(path).unwrap();
    assert_eq!(scene.views.len(), 33);
    assert_eq!(
        scene.n_used(),
        33,
        "{:?}",
        scene
            .views
            .iter()
            .filter_map(|v| v.excluded.clone())
            .collect::<Vec<_>>()
    );
    let fixture = exiftool_fixture();
    let first = &fixture[0];
    let origin = Geodetic::new(
        num(&first["GPSLatitude"]),
        num(&first["GPSLongitude"]),
        num(&first["GPSAltitude"]),
    );
    match scene.frame {
        Frame::Enu { origin: o } => {
            assert!((o.lat - origin.lat).abs() < 1e-12 && (o.h - origin.h).abs() < 1e-9)
        }
        Frame::Local => panic!("expected an ENU frame"),
    }
    let enu = EnuFrame::new(origin);
    for v in &scene.views {
        let rec = fixture
            .iter()
            .find(|r| r["FileName"].as_str() == Some(&v.name))
            .unwrap();
        let g = Geodetic::new(
            num(&rec["GPSLatitude"]),
            num(&rec["GPSLongitude"]),
            num(&rec["GPSAltitude"]),
        );
        assert!((v.translation_prior.unwrap() - enu.geodetic_to_enu(&g)).norm() < 1e-6);
        let r = v.rotation_prior.unwrap();
        // Nadir (gimbal pitch −90 or −89.9): the optical axis points down.
        assert!(
            r.column(2).dot(&Vec3::new(0.0, 0.0, -1.0)) > 0.5f64.to_radians().cos(),
            "{}",
            v.name
        );
        assert_eq!(v.intrinsics_source, IntrinsicsSource::XmpCalibration);
    }
    // The survey spans tens of metres, not kilometres (a sign error in lon/lat would show).
    let xs: Vec<f64> = scene
        .views
        .iter()
        .map(|v| v.translation_prior.unwrap().x)
        .collect();
    let span =
        xs.iter().cloned().fold(f64::MIN, f64::max) - xs.iter().cloned().fold(f64::MAX, f64::min);
    assert!(span > 5.0 && span < 200.0, "{span}");
}

#[test]
fn mirafiori_as_images_folder_and_as_scene() {
    check_mirafiori_scene(&mirafiori().join("images"));
    let s = load_scene(&mirafiori()).unwrap();
    assert_eq!(s.kind, SceneKind::Benchmark);
    check_mirafiori_scene(&mirafiori());
}

/// JPEG segments (marker, payload) before the scan, and the bytes from the scan on.
fn split_jpeg(bytes: &[u8]) -> (Vec<(u8, Vec<u8>)>, Vec<u8>) {
    let mut i = 2;
    let mut segs = Vec::new();
    loop {
        assert_eq!(bytes[i], 0xFF);
        let marker = bytes[i + 1];
        let len = u16::from_be_bytes([bytes[i + 2], bytes[i + 3]]) as usize;
        if marker == 0xDA {
            return (segs, bytes[i..].to_vec());
        }
        segs.push((marker, bytes[i + 4..i + 2 + len].to_vec()));
        i += 2 + len;
    }
}

fn join_jpeg(segs: &[(u8, Vec<u8>)], scan: &[u8]) -> Vec<u8> {
    let mut out = vec![0xFF, 0xD8];
    for (m, p) in segs {
        out.extend_from_slice(&[0xFF, *m]);
        out.extend_from_slice(&((p.len() + 2) as u16).to_be_bytes());
        out.extend_from_slice(p);
    }
    out.extend_from_slice(scan);
    out
}

fn small_jpeg(w: u32, h: u32) -> Vec<u8> {
    let img = image::RgbImage::from_fn(w, h, |x, y| image::Rgb([(x * 3) as u8, (y * 5) as u8, 90]));
    let mut buf = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut buf, 85)
        .encode_image(&img)
        .unwrap();
    buf
}

/// The APP1 (EXIF, XMP) segments of a real image on top of a small picture.
fn metadata_of(name: &str) -> Vec<(u8, Vec<u8>)> {
    let real = std::fs::read(mirafiori().join("images").join(name)).unwrap();
    let (segs, _) = split_jpeg(&real);
    segs.into_iter().filter(|(m, _)| *m == 0xE1).collect()
}

fn is_xmp(p: &[u8]) -> bool {
    p.starts_with(b"http://ns.adobe.com/xap/1.0/")
}

#[test]
fn odd_layouts_and_bad_files() {
    let dir = tempfile::tempdir().unwrap();
    let images = dir.path();
    let (small_segs, small_scan) = split_jpeg(&small_jpeg(160, 130));
    let frame_segs: Vec<_> = small_segs
        .iter()
        .filter(|(m, _)| *m != 0xE0)
        .cloned()
        .collect();
    let app1 = metadata_of("DJI_0010.JPG");

    // 1. Resized copy: EXIF and XMP describe 1600×1300, the file is 160×130.
    let mut segs = app1.clone();
    segs.extend(frame_segs.iter().cloned());
    std::fs::write(
        images.join("a01_resized.jpg"),
        join_jpeg(&segs, &small_scan),
    )
    .unwrap();
    // 2. XMP before EXIF.
    let mut segs: Vec<_> = app1.iter().filter(|(_, p)| is_xmp(p)).cloned().collect();
    segs.extend(app1.iter().filter(|(_, p)| !is_xmp(p)).cloned());
    segs.extend(frame_segs.iter().cloned());
    std::fs::write(
        images.join("a02_xmp_first.jpg"),
        join_jpeg(&segs, &small_scan),
    )
    .unwrap();
    // 3. No EXIF: position from DJI XMP only.
    let mut segs: Vec<_> = app1.iter().filter(|(_, p)| is_xmp(p)).cloned().collect();
    segs.extend(frame_segs.iter().cloned());
    std::fs::write(
        images.join("a03_xmp_only.jpg"),
        join_jpeg(&segs, &small_scan),
    )
    .unwrap();
    // 4. No metadata at all.
    std::fs::write(images.join("a04_bare.jpg"), small_jpeg(160, 130)).unwrap();
    // 5. Truncated, 6. not a JPEG, 7. too small.
    let full = join_jpeg(
        &{
            let mut s = app1.clone();
            s.extend(frame_segs.iter().cloned());
            s
        },
        &small_scan,
    );
    std::fs::write(images.join("a05_truncated.jpg"), &full[..full.len() - 200]).unwrap();
    std::fs::write(
        images.join("a06_not_jpeg.jpg"),
        b"GIF89a this is not a jpeg",
    )
    .unwrap();
    let (tiny_segs, tiny_scan) = split_jpeg(&small_jpeg(20, 20));
    let mut segs = app1.clone();
    segs.extend(tiny_segs.into_iter().filter(|(m, _)| *m != 0xE0));
    std::fs::write(images.join("a07_tiny.jpg"), join_jpeg(&segs, &tiny_scan)).unwrap();

    let scene = load_scene(images).unwrap();
    let get = |n: &str| scene.views.iter().find(|v| stem(&v.name) == n).unwrap();
    let resized = get("a01_resized");
    assert!(resized.is_used());
    assert_eq!((resized.width, resized.height), (160, 130));
    let k = resized.intrinsics.unwrap();
    assert!(
        (k.fx - 191.3333374).abs() < 1e-6
            && (k.cx - 80.0).abs() < 1e-9
            && (k.cy - 65.0).abs() < 1e-9
    );
    assert_eq!(k.width, 160);
    let xmp_first = get("a02_xmp_first");
    assert!(xmp_first.is_used() && xmp_first.intrinsics == resized.intrinsics);
    assert_eq!(xmp_first.translation_prior, resized.translation_prior);
    let xmp_only = get("a03_xmp_only");
    assert!(xmp_only.is_used());
    // DJI XMP carries 8 decimals of latitude and 2 of altitude: within a few cm of EXIF.
    let d = xmp_only.translation_prior.unwrap() - resized.translation_prior.unwrap();
    assert!(d.norm() < 0.05, "{d:?}");
    // Without EXIF there is no EXIF size: the calibration is taken at face value and refused
    // as implausible for a 160-px image (principal point far outside the centre).
    assert!(xmp_only.intrinsics.is_none());
    assert!(
        xmp_only.problems.iter().any(|p| p.contains("does not fit")),
        "{:?}",
        xmp_only.problems
    );
    let bare = get("a04_bare");
    assert!(bare
        .excluded
        .as_ref()
        .unwrap()
        .contains("no position prior"));
    assert!(get("a05_truncated")
        .excluded
        .as_ref()
        .unwrap()
        .contains("truncated"));
    assert!(get("a06_not_jpeg")
        .excluded
        .as_ref()
        .unwrap()
        .contains("not a JPEG"));
    assert!(get("a07_tiny")
        .excluded
        .as_ref()
        .unwrap()
        .contains("smaller than the minimum"));
}

#[test]
fn duplicate_names_refuse_the_scene() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("x.jpg"), small_jpeg(64, 64)).unwrap();
    std::fs::write(dir.path().join("X.JPG"), small_jpeg(64, 64)).unwrap();
    let err = load_scene(dir.path()).unwrap_err().to_string();
    assert!(err.contains("duplicate image names"), "{err}");
}

#[test]
fn priors_csv_plans_without_images_and_overrides_exif() {
    let dir = tempfile::tempdir().unwrap();
    let csv = "name,lat,lon,alt,rel_alt,yaw,pitch,fx,width,height\n\
               p2.jpg,45.0001,7.6,350,80,90,-90,3000,4000,3000\n\
               p1.jpg,45.0,7.6,350,80,90,-90,3000,4000,3000\n\
               p10.jpg,45.0002,7.6,nan,80,90,-90,3000,4000,3000\n";
    std::fs::write(dir.path().join("priors.csv"), csv).unwrap();
    let scene = load_scene(dir.path()).unwrap();
    assert_eq!(scene.kind, SceneKind::PriorsOnly);
    let names: Vec<&str> = scene.views.iter().map(|v| v.name.as_str()).collect();
    assert_eq!(names, ["p1.jpg", "p2.jpg", "p10.jpg"]);
    assert!(scene.views[0].is_used() && scene.views[1].is_used());
    assert!(scene.views[2]
        .excluded
        .as_ref()
        .unwrap()
        .contains("not finite"));
    let p2 = &scene.views[1];
    assert!((p2.translation_prior.unwrap().y - 11.1).abs() < 0.1);
    assert_eq!(p2.intrinsics.unwrap().cx, 2000.0);
    assert_eq!(p2.height_above_ground, Some(80.0));
    // Also readable through the file path itself.
    assert_eq!(
        load_scene(&dir.path().join("priors.csv")).unwrap().n_used(),
        2
    );
}

/// An XMP APP1 segment holding `body` inside one `rdf:Description`.
fn xmp_segment(body: &str) -> (u8, Vec<u8>) {
    let xml = format!(
        "<x:xmpmeta xmlns:x=\"adobe:ns:meta/\"><rdf:RDF xmlns:rdf=\"http://www.w3.org/1999/02/22-rdf-syntax-ns#\">\
         <rdf:Description {body}/></rdf:RDF></x:xmpmeta>"
    );
    let mut p = b"http://ns.adobe.com/xap/1.0/\0".to_vec();
    p.extend_from_slice(xml.as_bytes());
    (0xE1, p)
}

/// A small JPEG whose metadata is `segs`.
fn jpeg_with(segs: &[(u8, Vec<u8>)]) -> Vec<u8> {
    let (small_segs, small_scan) = split_jpeg(&small_jpeg(160, 130));
    let mut all = segs.to_vec();
    all.extend(small_segs.into_iter().filter(|(m, _)| *m != 0xE0));
    join_jpeg(&all, &small_scan)
}

#[test]
fn vendor_height_tags_and_what_the_altitude_means() {
    use geoff3d_io::scene::AltitudeKind;
    // The real survey: DJI with RTK (RtkFlag 50) writes ellipsoidal heights.
    let real = read_jpeg_meta(&mirafiori().join("images/DJI_0010.JPG")).unwrap();
    assert_eq!(real.altitude_kind, Some(AltitudeKind::Ellipsoidal));
    assert!(real
        .altitude_basis
        .as_deref()
        .unwrap()
        .contains("RtkFlag 50"));
    assert_eq!(
        real.height_above_ground_tag.as_deref(),
        Some("drone-dji:RelativeAltitude")
    );

    let dir = tempfile::tempdir().unwrap();
    let exif: Vec<_> = metadata_of("DJI_0010.JPG")
        .into_iter()
        .filter(|(_, p)| !is_xmp(p))
        .collect();
    // DJI EXIF with a DJI XMP that has no RTK flag: barometric altitude.
    let mut segs = exif.clone();
    segs.push(xmp_segment(
        "xmlns:drone-dji=\"http://www.dji.com/drone-dji/1.0/\" drone-dji:RelativeAltitude=\"+60.2\"",
    ));
    let p = dir.path().join("dji_no_rtk.jpg");
    std::fs::write(&p, jpeg_with(&segs)).unwrap();
    let m = read_jpeg_meta(&p).unwrap();
    assert_eq!(m.altitude_kind, Some(AltitudeKind::Barometric));
    assert_eq!(m.height_above_ground, Some(60.2));

    // Another make (the EXIF Make patched in place) with a Camera-schema height: the datum is
    // not assumed, the height above ground is read whatever the namespace.
    let mut other = exif.clone();
    for (_, payload) in &mut other {
        if let Some(at) = payload.windows(4).position(|w| w == b"DJI\0") {
            payload[at..at + 3].copy_from_slice(b"XYZ");
        }
    }
    other.push(xmp_segment(
        "xmlns:Camera=\"http://pix4d.com/camera/1.0/\" Camera:AboveGroundAltitude=\"61.5\"",
    ));
    let p = dir.path().join("other.jpg");
    std::fs::write(&p, jpeg_with(&other)).unwrap();
    let m = read_jpeg_meta(&p).unwrap();
    assert_eq!(m.make.as_deref(), Some("XYZ"));
    assert_eq!(m.altitude_kind, Some(AltitudeKind::Unknown));
    assert!(m
        .altitude_basis
        .as_deref()
        .unwrap()
        .contains("datum not stated"));
    assert_eq!(m.height_above_ground, Some(61.5));
    assert_eq!(
        m.height_above_ground_tag.as_deref(),
        Some("camera:AboveGroundAltitude")
    );
}

/// A serpentine of DJI images (position in XMP only) flying 100 m above a take-off at 250 m,
/// whose GNSS altitude drifts by `drift` metres over the flight.
fn drifting_survey(dir: &Path, drift: f64) {
    let n = 24;
    for i in 0..n {
        let (line, k) = (i / 8, i % 8);
        let east = if line % 2 == 0 { k } else { 7 - k } as f64 * 1.5e-4;
        let lat = 45.0 + line as f64 * 2.0e-4;
        let lon = 7.6 + east;
        let alt = 350.0 + drift * i as f64 / (n - 1) as f64;
        let seg = xmp_segment(&format!(
            "xmlns:drone-dji=\"http://www.dji.com/drone-dji/1.0/\" drone-dji:GpsLatitude=\"{lat}\" \
             drone-dji:GpsLongitude=\"{lon}\" drone-dji:AbsoluteAltitude=\"{alt:+.2}\" \
             drone-dji:RelativeAltitude=\"+100.00\" drone-dji:GimbalYawDegree=\"0\" drone-dji:GimbalPitchDegree=\"-90\""
        ));
        std::fs::write(dir.join(format!("D{i:03}.JPG")), jpeg_with(&[seg])).unwrap();
    }
}

#[test]
fn altitude_drift_is_reported_and_altitude_from_relative_corrects_it() {
    use geoff3d_io::scene::{load_scene_with, AltitudeFrom, LoadOptions};
    let dir = tempfile::tempdir().unwrap();
    drifting_survey(dir.path(), 100.0);
    let scene = load_scene(dir.path()).unwrap();
    assert_eq!(scene.n_used(), 24);
    assert_eq!(scene.warnings.len(), 1, "{:?}", scene.warnings);
    assert!(
        scene.warnings[0].contains("+100.0 m")
            && scene.warnings[0].contains("--altitude-from relative"),
        "{:?}",
        scene.warnings
    );
    let opts = LoadOptions {
        altitude_from: AltitudeFrom::Relative,
        ..Default::default()
    };
    let fixed = load_scene_with(dir.path(), &opts, &|_, _| {}).unwrap();
    assert!(fixed.warnings.is_empty(), "{:?}", fixed.warnings);
    assert!(fixed.notes.iter().any(|n| n.contains("take-off height")));
    let z: Vec<f64> = fixed
        .views
        .iter()
        .map(|v| v.translation_prior.unwrap().z)
        .collect();
    // Constant height now; ENU z of a flat flight curves with the Earth by < 1 cm over 100 m.
    let spread = z.iter().fold(f64::NEG_INFINITY, |a, b| a.max(*b))
        - z.iter().fold(f64::INFINITY, |a, b| a.min(*b));
    assert!(spread < 0.05, "{z:?}");
    // A clean flight gives no warning at all.
    let clean = tempfile::tempdir().unwrap();
    drifting_survey(clean.path(), 0.0);
    assert!(load_scene(clean.path()).unwrap().warnings.is_empty());
}

//! Everything a drone image says about itself: real pixel size, GNSS position, attitude,
//! intrinsics and capture time, read from the JPEG headers, EXIF and DJI / senseFly XMP.
//!
//! Intrinsics, in order: DJI XMP calibration (`CalibratedFocalLength`,
//! `CalibratedOpticalCenter{X,Y}`, pixels of the full-size image); EXIF focal length with the
//! focal-plane resolution (the sensor size); EXIF 35 mm-equivalent focal length (36 mm across
//! the long side). All are rescaled to the REAL decoded pixel size: resized copies keep the
//! original EXIF and XMP, so the tags describe the original image, not the file.

use crate::error::{IoError, Result};
use crate::jpeg::read_jpeg_headers;
use crate::scene::{AltitudeKind, IntrinsicsSource};
use crate::xmp::{parse_xmp, XmpProps};
use exif::{In, Tag, Value};
use geoff3d_core::rotation::{c2w_from_airframe_nadir_camera_deg, c2w_from_yaw_pitch_roll_deg};
use geoff3d_core::{Geodetic, Mat3, Pinhole};
use std::path::Path;

/// Where an attitude came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AttitudeSource {
    /// DJI gimbal angles (camera attitude; yaw from north, pitch −90 = nadir).
    DjiGimbal,
    /// senseFly airframe heading/pitch/roll with a nadir-mounted camera.
    SenseflyAirframe,
}

/// Metadata of one image.
#[derive(Clone, Debug)]
pub struct ImageMeta {
    pub width: u32,
    pub height: u32,
    pub position: Option<Geodetic>,
    pub altitude_kind: Option<AltitudeKind>,
    /// Why the altitude has that kind (the vendor rule that applied).
    pub altitude_basis: Option<String>,
    /// Height above ground / take-off (m).
    pub height_above_ground: Option<f64>,
    /// The tag it came from (`prefix:LocalName`).
    pub height_above_ground_tag: Option<String>,
    /// EXIF `Make` (or the vendor an XMP namespace names).
    pub make: Option<String>,
    /// Camera-to-world rotation (ENU world, OpenCV camera).
    pub rotation: Option<(Mat3, AttitudeSource)>,
    pub intrinsics: Option<(Pinhole, IntrinsicsSource)>,
    pub capture_time: Option<String>,
    pub problems: Vec<String>,
}

fn rational_f64(v: &Value, i: usize) -> Option<f64> {
    match v {
        Value::Rational(r) => r.get(i).filter(|x| x.denom != 0).map(|x| x.to_f64()),
        Value::SRational(r) => r.get(i).filter(|x| x.denom != 0).map(|x| x.to_f64()),
        Value::Short(_) | Value::Long(_) => v.get_uint(i).map(|x| x as f64),
        _ => None,
    }
}

fn ascii(v: &Value) -> Option<String> {
    match v {
        Value::Ascii(parts) => parts
            .first()
            .map(|p| String::from_utf8_lossy(p).trim().to_string()),
        _ => None,
    }
}

struct ExifFields {
    gps: Option<(f64, f64)>,
    alt: Option<f64>,
    focal_mm: Option<f64>,
    focal_35mm: Option<f64>,
    /// Pixels per millimetre on the sensor, (x, y).
    focal_plane_px_per_mm: Option<(f64, f64)>,
    /// Image size the tags were written for.
    size: Option<(u32, u32)>,
    time: Option<String>,
    orientation: Option<u32>,
    make: Option<String>,
}

fn read_exif_fields(raw: Vec<u8>, problems: &mut Vec<String>) -> Option<ExifFields> {
    let exif = match exif::Reader::new().continue_on_error(true).read_raw(raw) {
        Ok(e) => e,
        Err(e) => match e.distill_partial_result(|errs| {
            problems.push(format!(
                "EXIF partly unreadable ({} errors; first: {})",
                errs.len(),
                errs[0]
            ))
        }) {
            Ok(e) => e,
            Err(e) => {
                problems.push(format!("EXIF unreadable: {e}"));
                return None;
            }
        },
    };
    let get = |t: Tag| exif.get_field(t, In::PRIMARY).map(|f| &f.value);
    let dms = |t: Tag| -> Option<f64> {
        let v = get(t)?;
        Some(
            rational_f64(v, 0)?
                + rational_f64(v, 1).unwrap_or(0.0) / 60.0
                + rational_f64(v, 2).unwrap_or(0.0) / 3600.0,
        )
    };
    let reference = |t: Tag| get(t).and_then(ascii).map(|s| s.to_ascii_uppercase());
    let gps = match (dms(Tag::GPSLatitude), dms(Tag::GPSLongitude)) {
        (Some(lat), Some(lon)) => {
            let lat = if reference(Tag::GPSLatitudeRef).as_deref() == Some("S") {
                -lat
            } else {
                lat
            };
            let lon = if reference(Tag::GPSLongitudeRef).as_deref() == Some("W") {
                -lon
            } else {
                lon
            };
            Some((lat, lon))
        }
        _ => None,
    };
    let alt = get(Tag::GPSAltitude)
        .and_then(|v| rational_f64(v, 0))
        .map(|a| {
            let below = get(Tag::GPSAltitudeRef).and_then(|v| match v {
                Value::Byte(b) => b.first().copied(),
                _ => v.get_uint(0).map(|x| x as u8),
            });
            if below == Some(1) {
                -a
            } else {
                a
            }
        });
    let unit_mm = match get(Tag::FocalPlaneResolutionUnit).and_then(|v| v.get_uint(0)) {
        Some(3) => Some(10.0),
        Some(4) => Some(1.0),
        Some(5) => Some(1e-3),
        Some(2) | None => Some(25.4),
        Some(_) => None,
    };
    let focal_plane_px_per_mm = match (
        get(Tag::FocalPlaneXResolution).and_then(|v| rational_f64(v, 0)),
        get(Tag::FocalPlaneYResolution).and_then(|v| rational_f64(v, 0)),
        unit_mm,
    ) {
        (Some(x), y, Some(u)) if x > 0.0 => Some((x / u, y.filter(|y| *y > 0.0).unwrap_or(x) / u)),
        _ => None,
    };
    let size = match (
        get(Tag::PixelXDimension).and_then(|v| v.get_uint(0)),
        get(Tag::PixelYDimension).and_then(|v| v.get_uint(0)),
    ) {
        (Some(w), Some(h)) if w > 0 && h > 0 => Some((w, h)),
        _ => None,
    };
    Some(ExifFields {
        gps,
        alt,
        focal_mm: get(Tag::FocalLength)
            .and_then(|v| rational_f64(v, 0))
            .filter(|f| *f > 0.0),
        focal_35mm: get(Tag::FocalLengthIn35mmFilm)
            .and_then(|v| v.get_uint(0))
            .map(|f| f as f64)
            .filter(|f| *f > 0.0),
        focal_plane_px_per_mm,
        size,
        time: get(Tag::DateTimeOriginal)
            .and_then(ascii)
            .or_else(|| get(Tag::DateTime).and_then(ascii)),
        orientation: get(Tag::Orientation).and_then(|v| v.get_uint(0)),
        make: get(Tag::Make).and_then(ascii).filter(|m| !m.is_empty()),
    })
}

/// A focal length is plausible when the horizontal field of view is between 5° and 170°.
fn plausible(cam: &Pinhole) -> bool {
    let fov = cam.hfov_deg();
    cam.is_valid() && (5.0..=170.0).contains(&fov)
}

fn intrinsics(
    width: u32,
    height: u32,
    xmp: &XmpProps,
    exif: Option<&ExifFields>,
    problems: &mut Vec<String>,
) -> Option<(Pinhole, IntrinsicsSource)> {
    // The image size the tags describe: EXIF's, else the file's.
    let (ref_w, ref_h) = exif.and_then(|e| e.size).unwrap_or((width, height));
    let sx = width as f64 / ref_w as f64;
    let sy = height as f64 / ref_h as f64;
    if (sx - sy).abs() > 0.02 * sx.max(sy) {
        problems.push(format!(
            "EXIF size {ref_w}×{ref_h} and real size {width}×{height} differ in aspect ratio; intrinsics scaled per axis"
        ));
    }
    if let Some(f) = xmp.dji_f64("CalibratedFocalLength") {
        let cx = xmp
            .dji_f64("CalibratedOpticalCenterX")
            .unwrap_or(0.5 * ref_w as f64);
        let cy = xmp
            .dji_f64("CalibratedOpticalCenterY")
            .unwrap_or(0.5 * ref_h as f64);
        let cam = Pinhole::new(f * sx, f * sy, cx * sx, cy * sy, width, height);
        let centred = (cam.cx - 0.5 * width as f64).abs() < 0.25 * width as f64
            && (cam.cy - 0.5 * height as f64).abs() < 0.25 * height as f64;
        if plausible(&cam) && centred {
            return Some((cam, IntrinsicsSource::XmpCalibration));
        }
        problems.push(format!(
            "DJI calibration (f = {f}, c = ({cx}, {cy})) does not fit a {width}×{height} image; ignored"
        ));
    }
    let centre = (0.5 * width as f64, 0.5 * height as f64);
    if let Some(e) = exif {
        if let (Some(f), Some((px, py))) = (e.focal_mm, e.focal_plane_px_per_mm) {
            let cam = Pinhole::new(f * px * sx, f * py * sy, centre.0, centre.1, width, height);
            if plausible(&cam) {
                return Some((cam, IntrinsicsSource::ExifSensor));
            }
            problems.push(format!("EXIF focal length {f} mm with the focal-plane resolution gives an implausible camera; ignored"));
        }
        if let Some(f35) = e.focal_35mm {
            let f = f35 / 36.0 * width.max(height) as f64;
            let cam = Pinhole::new(f, f, centre.0, centre.1, width, height);
            if plausible(&cam) {
                return Some((cam, IntrinsicsSource::Exif35mm));
            }
            problems.push(format!(
                "EXIF 35 mm-equivalent focal length {f35} mm is implausible; ignored"
            ));
        }
    }
    None
}

/// Local names of above-ground (or above-take-off) heights in drone metadata, in order of
/// preference, read from ANY XMP namespace so that one list covers the vendors: DJI
/// `drone-dji:RelativeAltitude` and Parrot's `AltitudeFromTakeOff` (the names exiftool's DJI
/// and Parrot tables use), the senseFly/AgEagle and `Camera:` schema names, and the generic
/// spellings other firmwares write. The first name found wins.
pub const ABOVE_GROUND_TAGS: [&str; 7] = [
    "RelativeAltitude",
    "HeightAboveGround",
    "AboveGroundAltitude",
    "AGLAltitude",
    "AltitudeAboveGround",
    "AltitudeFromTakeOff",
    "RelativeHeight",
];

/// Height above ground (m) and the tag it came from.
fn height_above_ground(xmp: &XmpProps) -> Option<(f64, String)> {
    xmp.any_f64(&ABOVE_GROUND_TAGS)
        .filter(|(h, _)| h.is_finite())
}

/// A vendor named by an XMP namespace, for images whose EXIF has no `Make`.
fn xmp_vendor(xmp: &XmpProps) -> Option<&'static str> {
    [
        ("drone-dji", "DJI"),
        ("sensefly", "senseFly"),
        ("drone-parrot", "Parrot"),
        ("drone-skydio", "Skydio"),
        ("micasense", "MicaSense"),
    ]
    .into_iter()
    .find(|(ns, _)| xmp.has_namespace(ns))
    .map(|(_, vendor)| vendor)
}

/// What a vendor's GPS altitude is measured from, and why we think so. DJI writes heights
/// above the WGS84 ellipsoid when its RTK module positions the aircraft (`RtkFlag` > 0:
/// 16 single, 34 float, 50 fixed) and a barometric altitude otherwise (DJI's own statement,
/// and what surveys show: it drifts with the air pressure). Every other camera gets
/// `Unknown`: EXIF calls GPSAltitude "above sea level", but vendors do not agree on it.
pub fn altitude_convention(make: Option<&str>, xmp: &XmpProps) -> (AltitudeKind, String) {
    let is_dji = make.is_some_and(|m| m.to_ascii_uppercase().starts_with("DJI"))
        || xmp.has_namespace("drone-dji");
    if is_dji {
        return match xmp.dji_f64("RtkFlag") {
            Some(flag) if flag > 0.0 => (
                AltitudeKind::Ellipsoidal,
                format!("DJI with RTK (RtkFlag {flag}): WGS84 ellipsoidal height"),
            ),
            _ => (
                AltitudeKind::Barometric,
                "DJI without RTK: barometric altitude (not a geodetic height; may drift)".into(),
            ),
        };
    }
    let who = make.unwrap_or("camera of unknown make");
    (
        AltitudeKind::Unknown,
        format!("{who}: EXIF GPS altitude, vertical datum not stated"),
    )
}

fn valid_position(lat: f64, lon: f64, alt: f64) -> bool {
    lat.is_finite() && lon.is_finite() && alt.is_finite() && lat.abs() <= 90.0 && lon.abs() <= 180.0
}

/// Read the metadata of a JPEG. Errors mean the file cannot be used at all (not a JPEG,
/// corrupt or truncated); missing tags are `None` with a note in `problems`.
pub fn read_jpeg_meta(path: &Path) -> Result<ImageMeta> {
    let headers = read_jpeg_headers(path)?;
    let mut problems = Vec::new();
    let exif = headers
        .exif
        .and_then(|raw| read_exif_fields(raw, &mut problems));
    let xmp = headers.xmp.as_deref().map(parse_xmp).unwrap_or_default();
    let (width, height) = (headers.width, headers.height);
    if let Some(o) = exif
        .as_ref()
        .and_then(|e| e.orientation)
        .filter(|o| *o != 1)
    {
        problems.push(format!(
            "EXIF orientation {o} ignored: pixels are used as stored"
        ));
    }

    // Position: EXIF GPS, else the DJI XMP copy.
    let mut position = None;
    let mut altitude_kind: Option<AltitudeKind> = None;
    if let Some((lat, lon)) = exif.as_ref().and_then(|e| e.gps) {
        let alt = exif
            .as_ref()
            .and_then(|e| e.alt)
            .or_else(|| xmp.dji_f64("AbsoluteAltitude"));
        match alt {
            Some(alt) if valid_position(lat, lon, alt) && !(lat == 0.0 && lon == 0.0) => {
                position = Some(Geodetic::new(lat, lon, alt));
            }
            Some(_) => problems.push(format!(
                "EXIF GPS position ({lat}, {lon}) is invalid (no fix?)"
            )),
            None => problems.push("EXIF GPS has latitude/longitude but no altitude".into()),
        }
    }
    if position.is_none() {
        let lat = xmp
            .dji_f64("GpsLatitude")
            .or_else(|| xmp.dji_f64("Latitude"));
        let lon = xmp
            .dji_f64("GpsLongitude")
            .or_else(|| xmp.dji_f64("GpsLongtitude"))
            .or_else(|| xmp.dji_f64("Longitude"));
        if let (Some(lat), Some(lon), Some(alt)) = (lat, lon, xmp.dji_f64("AbsoluteAltitude")) {
            if valid_position(lat, lon, alt) && !(lat == 0.0 && lon == 0.0) {
                position = Some(Geodetic::new(lat, lon, alt));
                problems.push("position from DJI XMP (no usable EXIF GPS)".into());
            }
        }
    }
    if position.is_none() {
        problems.push("no GPS position in EXIF or XMP".into());
    }

    let (height_above_ground, height_above_ground_tag) = match height_above_ground(&xmp) {
        Some((h, tag)) => (Some(h), Some(tag)),
        None => (None, None),
    };
    let make = exif
        .as_ref()
        .and_then(|e| e.make.clone())
        .or_else(|| xmp_vendor(&xmp).map(str::to_string));
    let (kind, basis) = altitude_convention(make.as_deref(), &xmp);
    if position.is_some() {
        altitude_kind = Some(kind);
    }
    let altitude_basis = position.is_some().then_some(basis);

    let dji_gimbal = (
        xmp.dji_f64("GimbalYawDegree"),
        xmp.dji_f64("GimbalPitchDegree"),
        xmp.dji_f64("GimbalRollDegree"),
    );
    let sensefly = (
        xmp.sensefly_f64(&["Heading", "Yaw"]),
        xmp.sensefly_f64(&["PitchAngle", "Pitch"]),
        xmp.sensefly_f64(&["RollAngle", "Roll"]),
    );
    let rotation = match (dji_gimbal, sensefly) {
        ((Some(y), Some(p), r), _) if y.is_finite() && p.is_finite() => Some((
            c2w_from_yaw_pitch_roll_deg(y, p, r.filter(|r| r.is_finite()).unwrap_or(0.0)),
            AttitudeSource::DjiGimbal,
        )),
        (_, (Some(h), p, r)) if h.is_finite() => Some((
            c2w_from_airframe_nadir_camera_deg(
                h,
                p.filter(|x| x.is_finite()).unwrap_or(0.0),
                r.filter(|x| x.is_finite()).unwrap_or(0.0),
            ),
            AttitudeSource::SenseflyAirframe,
        )),
        _ => None,
    };

    let intrinsics = intrinsics(width, height, &xmp, exif.as_ref(), &mut problems);
    Ok(ImageMeta {
        width,
        height,
        position,
        altitude_kind,
        altitude_basis,
        height_above_ground,
        height_above_ground_tag,
        make,
        rotation,
        intrinsics,
        capture_time: exif.and_then(|e| e.time),
        problems,
    })
}

/// Pixel size of a non-JPEG image (PNG, TIFF, BMP) from its header.
pub fn read_image_size(path: &Path) -> Result<(u32, u32)> {
    image::ImageReader::open(path)
        .map_err(|e| IoError::io(path, e))?
        .with_guessed_format()
        .map_err(|e| IoError::io(path, e))?
        .into_dimensions()
        .map_err(|e| IoError::format(path, format!("cannot read image header: {e}")))
}

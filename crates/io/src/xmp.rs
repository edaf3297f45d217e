//! Drone XMP: the `drone-dji:*` attributes of DJI images, the `sensefly:*` properties of
//! senseFly images and every other namespaced simple property (Parrot `drone-parrot:*`,
//! Skydio `drone-skydio:*`, Autel, the Pix4D/MicaSense `Camera:*` schema, …), written either
//! as attributes of `rdf:Description` or as child elements; both forms are read.

use quick_xml::events::Event;
use std::collections::BTreeMap;

/// Properties of one vendor namespace, keyed by local name (e.g. `GimbalYawDegree`).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct XmpProps {
    pub dji: BTreeMap<String, String>,
    pub sensefly: BTreeMap<String, String>,
    /// Every namespaced simple property, keyed by (lower-case prefix, local name), the
    /// vendor ones above included. Structural RDF/XMP containers are left out.
    pub all: BTreeMap<(String, String), String>,
}

impl XmpProps {
    /// The first property whose local name is one of `names` (ASCII case-insensitive), in the
    /// order of `names`, from any namespace: with the prefix it was found under.
    pub fn any_f64(&self, names: &[&str]) -> Option<(f64, String)> {
        names.iter().find_map(|n| {
            self.all
                .iter()
                .filter(|((_, local), _)| local.eq_ignore_ascii_case(n))
                .find_map(|((prefix, local), v)| {
                    parse_number(v).map(|x| (x, format!("{prefix}:{local}")))
                })
        })
    }

    /// Whether any property uses the namespace `prefix` (lower case).
    pub fn has_namespace(&self, prefix: &str) -> bool {
        self.all.keys().any(|(p, _)| p == prefix)
    }

    /// A DJI property as a number (DJI writes `+106.80`).
    pub fn dji_f64(&self, key: &str) -> Option<f64> {
        self.dji.get(key).and_then(|v| parse_number(v))
    }

    /// A senseFly property as a number; the first of `keys` that is present.
    pub fn sensefly_f64(&self, keys: &[&str]) -> Option<f64> {
        keys.iter().find_map(|k| {
            self.sensefly
                .iter()
                .find(|(name, _)| name.eq_ignore_ascii_case(k))
                .and_then(|(_, v)| parse_number(v))
        })
    }
}

/// Parse a number as written in XMP: optional sign, optional trailing unit or hemisphere.
pub fn parse_number(s: &str) -> Option<f64> {
    let t = s.trim();
    let end = t
        .char_indices()
        .find(|&(i, c)| {
            !(c.is_ascii_digit()
                || c == '.'
                || ((c == '+' || c == '-') && i == 0)
                || c == 'e'
                || c == 'E')
        })
        .map(|(i, _)| i)
        .unwrap_or(t.len());
    let v: f64 = t[..end].parse().ok()?;
    // A hemisphere letter after the number ("45.1 S") flips the sign.
    let rest = t[end..].trim().to_ascii_uppercase();
    if rest == "S" || rest == "W" {
        Some(-v)
    } else {
        Some(v)
    }
}

/// Prefixes of the XMP/RDF structure itself (not properties a vendor writes).
const STRUCTURAL_PREFIXES: [&str; 3] = ["x", "rdf", "xmlns"];

/// A namespaced name split into (lower-case prefix, local name).
fn split_qname(qname: &[u8]) -> Option<(String, String)> {
    let name = std::str::from_utf8(qname).ok()?;
    let (prefix, local) = name.split_once(':')?;
    let prefix = prefix.to_ascii_lowercase();
    if STRUCTURAL_PREFIXES.contains(&prefix.as_str()) || local.is_empty() {
        return None;
    }
    Some((prefix, local.to_string()))
}

impl XmpProps {
    /// Record one property (the first value of a name wins).
    fn insert(&mut self, (prefix, local): (String, String), value: String) {
        match prefix.as_str() {
            "drone-dji" => {
                self.dji.entry(local.clone()).or_insert(value.clone());
            }
            "sensefly" => {
                self.sensefly.entry(local.clone()).or_insert(value.clone());
            }
            _ => {}
        }
        self.all.entry((prefix, local)).or_insert(value);
    }
}

/// Extract the DJI and senseFly properties of an XMP packet. Malformed XML yields what could
/// be read before the error (XMP is advisory: a broken packet must not lose the EXIF GPS).
pub fn parse_xmp(xml: &str) -> XmpProps {
    let mut props = XmpProps::default();
    let mut reader = quick_xml::Reader::from_str(xml);
    let mut open: Option<(String, String)> = None;
    loop {
        match reader.read_event() {
            Ok(Event::Start(e)) | Ok(Event::Empty(e)) => {
                for attr in e.attributes().flatten() {
                    if let Some(name) = split_qname(attr.key.as_ref()) {
                        let value = attr
                            .unescape_value()
                            .map(|v| v.into_owned())
                            .unwrap_or_default();
                        props.insert(name, value);
                    }
                }
                open = split_qname(e.name().as_ref());
            }
            Ok(Event::Text(t)) => {
                if let Some(name) = open.take() {
                    let value = t
                        .unescape()
                        .map(|v| v.trim().to_string())
                        .unwrap_or_default();
                    if !value.is_empty() {
                        props.insert(name, value);
                    }
                }
            }
            Ok(Event::End(_)) => open = None,
            Ok(Event::Eof) | Err(_) => break,
            _ => {}
        }
    }
    props
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dji_attributes() {
        let xml = r#"<x:xmpmeta xmlns:x="adobe:ns:meta/"><rdf:RDF xmlns:rdf="r"><rdf:Description
            xmlns:drone-dji="http://www.dji.com/drone-dji/1.0/"
            drone-dji:GimbalYawDegree="+106.80" drone-dji:GimbalPitchDegree="-90.00"
            drone-dji:CalibratedFocalLength="1913.333374"/></rdf:RDF></x:xmpmeta>"#;
        let p = parse_xmp(xml);
        assert_eq!(p.dji_f64("GimbalYawDegree"), Some(106.8));
        assert_eq!(p.dji_f64("GimbalPitchDegree"), Some(-90.0));
        assert_eq!(p.dji_f64("CalibratedFocalLength"), Some(1913.333374));
    }

    #[test]
    fn sensefly_elements() {
        let xml = r#"<x:xmpmeta><rdf:RDF><rdf:Description xmlns:senseFly="http://www.sensefly.com/sensefly/1.0/">
            <senseFly:Heading>271.5</senseFly:Heading><senseFly:PitchAngle>-2.0</senseFly:PitchAngle>
            <senseFly:RollAngle>1.25</senseFly:RollAngle></rdf:Description></rdf:RDF></x:xmpmeta>"#;
        let p = parse_xmp(xml);
        assert_eq!(p.sensefly_f64(&["Heading"]), Some(271.5));
        assert_eq!(p.sensefly_f64(&["pitchangle"]), Some(-2.0));
        assert_eq!(p.sensefly_f64(&["RollAngle"]), Some(1.25));
    }

    #[test]
    fn other_vendors_namespaces_are_kept() {
        let xml = r#"<x:xmpmeta><rdf:RDF><rdf:Description
            xmlns:drone-parrot="http://www.parrot.com/drone-parrot/1.0/"
            drone-parrot:CameraPitchDegree="-90.0">
            <Camera:AboveGroundAltitude>61.5</Camera:AboveGroundAltitude>
            </rdf:Description></rdf:RDF></x:xmpmeta>"#;
        let p = parse_xmp(xml);
        assert_eq!(
            p.any_f64(&["HeightAboveGround", "AboveGroundAltitude"]),
            Some((61.5, "camera:AboveGroundAltitude".to_string()))
        );
        assert!(p.has_namespace("drone-parrot"));
        assert!(p.dji.is_empty() && p.sensefly.is_empty());
        // The RDF structure itself is not a property.
        assert!(!p.all.keys().any(|(prefix, _)| prefix == "rdf"));
    }

    #[test]
    fn numbers_and_broken_xml() {
        assert_eq!(parse_number("+44.47"), Some(44.47));
        assert_eq!(parse_number("12.5 m"), Some(12.5));
        assert_eq!(parse_number("7.6 W"), Some(-7.6));
        assert_eq!(parse_number("abc"), None);
        let p = parse_xmp("<a drone-dji:RelativeAltitude=\"+1.5\"><b><<<");
        assert_eq!(p.dji_f64("RelativeAltitude"), Some(1.5));
    }
}

//! The bytes of a LAS 1.4 file with LAZ-compressed points around its chunks, written here
//! rather than through the `las` crate so that the chunks can be compressed apart (in
//! parallel, or in other processes) and put together: the header, the VLRs (the COPC info
//! first for a COPC file, the LASzip record with variable-size chunks, the CRS as OGC WKT),
//! the chunk-table offset, then the caller's chunks and chunk table. Point format 7 (RGB) or
//! 6 without colours, 1 mm scale, every point return 1 of 1.

use laz::record::{LayeredPointRecordCompressor, RecordCompressor};
use std::io::Write;

/// Bytes of a LAS 1.4 header.
const HEADER_LEN: u16 = 375;
/// Bytes of a VLR header; of an extended VLR header.
pub(crate) const VLR_HEADER_LEN: u64 = 54;
pub(crate) const EVLR_HEADER_LEN: u64 = 60;
/// Bytes of the COPC info record.
const INFO_LEN: u64 = 160;
/// Bit 7 of the point format marks LAZ-compressed points; bit 4 of the global encoding says
/// the CRS is WKT.
const COMPRESSED_FORMAT_BIT: u8 = 0x80;
const WKT_GLOBAL_ENCODING: u16 = 1 << 4;

pub const COPC_USER_ID: &str = "copc";
pub const INFO_RECORD_ID: u16 = 1;
pub const HIERARCHY_RECORD_ID: u16 = 1000;
const WKT_USER_ID: &str = "LASF_Projection";
const WKT_RECORD_ID: u16 = 2112;

/// One point as stored: its quantised coordinates and colour.
pub struct PointRecord {
    pub xyz: [i32; 3],
    pub rgb: Option<[u8; 3]>,
}

/// The COPC info VLR's values: the octree's cube (centre, half the edge) and the point
/// spacing at its root.
#[derive(Clone, Copy, Debug)]
pub struct CopcInfo {
    pub center: [f64; 3],
    pub halfsize: f64,
    pub root_spacing: f64,
}

/// The values only known once the chunks are written.
#[derive(Default)]
pub struct Patch {
    pub chunk_table_offset: u64,
    /// COPC only: where the hierarchy EVLR starts and how many entries it holds.
    pub evlr_offset: u64,
    pub hierarchy_entries: u64,
}

/// Bytes of one hierarchy entry (COPC).
pub(crate) const ENTRY_LEN: u64 = 32;

/// Codes point records as LAZ chunks (layered point-14 coding, each chunk decodable on its
/// own) in point format 7, or 6 without colours.
pub struct PointCoder {
    format: u8,
    laz: laz::LazVlr,
}

impl PointCoder {
    pub fn new(has_color: bool) -> Result<PointCoder, String> {
        let format = if has_color { 7 } else { 6 };
        let laz = laz::LazVlrBuilder::default()
            .with_point_format(format, 0)
            .map_err(|e| e.to_string())?
            .with_variable_chunk_size()
            .build();
        Ok(PointCoder { format, laz })
    }

    fn record_len(&self) -> usize {
        if self.format == 7 {
            36
        } else {
            30
        }
    }

    /// Points as one LAZ chunk.
    pub fn compress_chunk(
        &self,
        records: impl ExactSizeIterator<Item = PointRecord>,
    ) -> std::io::Result<Vec<u8>> {
        // Every field this writer leaves at zero stays as the buffer starts; the record is
        // X, Y, Z (i32), intensity, return byte, classification flags, class, user data, scan
        // angle, point source id, GPS time, then R, G, B (u16) in point format 7.
        let len = self.record_len();
        let mut raw = vec![0u8; records.len() * len];
        for (dst, r) in raw.chunks_exact_mut(len).zip(records) {
            for (k, v) in r.xyz.iter().enumerate() {
                dst[4 * k..4 * k + 4].copy_from_slice(&v.to_le_bytes());
            }
            dst[14] = 0x11; // return 1 of 1
            if self.format == 7 {
                // 8-bit colours spread over the 16-bit range (LAS convention).
                for (k, c) in r.rgb.unwrap_or_default().into_iter().enumerate() {
                    dst[30 + 2 * k..32 + 2 * k]
                        .copy_from_slice(&(u16::from(c) * 257).to_le_bytes());
                }
            }
        }
        let mut compressor = LayeredPointRecordCompressor::new(Vec::new());
        compressor
            .set_fields_from(self.laz.items())
            .map_err(std::io::Error::other)?;
        compressor.compress_many(&raw)?;
        compressor.done()?;
        Ok(compressor.into_inner())
    }
}

/// Everything of the file but its chunks, fixed before the first chunk is compressed.
pub struct Layout {
    points: u64,
    offsets: [f64; 3],
    bounds: [[f64; 3]; 2],
    copc: Option<CopcInfo>,
    coder: PointCoder,
    laz_bytes: Vec<u8>,
    wkt: Vec<u8>,
}

pub(crate) fn fixed<const N: usize>(text: &str) -> [u8; N] {
    let mut out = [0u8; N];
    out[..text.len()].copy_from_slice(text.as_bytes());
    out
}

fn vlr(user: &str, record: u16, description: &str, data: Vec<u8>) -> std::io::Result<Vec<u8>> {
    let len = u16::try_from(data.len())
        .map_err(|_| std::io::Error::other(format!("VLR {user}/{record} over 65535 bytes")))?;
    let mut out = Vec::with_capacity(VLR_HEADER_LEN as usize + data.len());
    las::raw::Vlr {
        reserved: 0,
        user_id: fixed(user),
        record_id: record,
        record_length_after_header: las::raw::vlr::RecordLength::Vlr(len),
        description: fixed(description),
        data,
    }
    .write_to(&mut out)
    .map_err(std::io::Error::other)?;
    Ok(out)
}

impl Layout {
    /// `copc`: the file is a COPC file (its info VLR first, a hierarchy EVLR after the
    /// points); `None`: a plain LAZ file.
    pub fn new(
        points: u64,
        has_color: bool,
        offsets: [f64; 3],
        bounds: [[f64; 3]; 2],
        copc: Option<CopcInfo>,
        wkt: &str,
    ) -> Result<Layout, String> {
        let coder = PointCoder::new(has_color)?;
        let mut laz_bytes = Vec::new();
        coder
            .laz
            .write_to(&mut laz_bytes)
            .map_err(|e| e.to_string())?;
        // LAS 1.4: the WKT record is a NUL-terminated string.
        let mut wkt = wkt.as_bytes().to_vec();
        wkt.push(0);
        if wkt.len() > usize::from(u16::MAX) {
            return Err("the CRS WKT is over 65535 bytes".into());
        }
        Ok(Layout {
            points,
            offsets,
            bounds,
            copc,
            coder,
            laz_bytes,
            wkt,
        })
    }

    pub fn coder(&self) -> &PointCoder {
        &self.coder
    }

    pub fn laz_vlr(&self) -> &laz::LazVlr {
        &self.coder.laz
    }

    fn vlr_count(&self) -> u32 {
        if self.copc.is_some() {
            3
        } else {
            2
        }
    }

    fn offset_to_point_data(&self) -> u64 {
        let info = if self.copc.is_some() { INFO_LEN } else { 0 };
        u64::from(HEADER_LEN)
            + u64::from(self.vlr_count()) * VLR_HEADER_LEN
            + info
            + self.laz_bytes.len() as u64
            + self.wkt.len() as u64
    }

    /// Where the first chunk starts: after the point data's i64 chunk-table offset.
    pub fn first_chunk_offset(&self) -> u64 {
        self.offset_to_point_data() + 8
    }

    /// The header, the VLRs and the chunk-table offset; with `patch` None, placeholders where
    /// the values of the finished file go (the same length).
    pub fn write_prefix(&self, w: &mut impl Write, patch: Option<Patch>) -> std::io::Result<()> {
        let patch = patch.unwrap_or_default();
        let [min, max] = self.bounds;
        let mut by_return = [0u64; 15];
        by_return[0] = self.points;
        let header = las::raw::Header {
            global_encoding: WKT_GLOBAL_ENCODING,
            version: las::Version::new(1, 4),
            system_identifier: fixed("OTHER"),
            generating_software: fixed(concat!("geoff3d ", env!("CARGO_PKG_VERSION"))),
            header_size: HEADER_LEN,
            offset_to_point_data: u32::try_from(self.offset_to_point_data())
                .map_err(|_| std::io::Error::other("VLRs over 4 GiB"))?,
            number_of_variable_length_records: self.vlr_count(),
            point_data_record_format: self.coder.format | COMPRESSED_FORMAT_BIT,
            point_data_record_length: self.coder.record_len() as u16,
            // Point formats 6-10 keep the legacy counts at zero (LAS 1.4).
            number_of_point_records: 0,
            number_of_points_by_return: [0; 5],
            x_scale_factor: crate::las::LAS_SCALE,
            y_scale_factor: crate::las::LAS_SCALE,
            z_scale_factor: crate::las::LAS_SCALE,
            x_offset: self.offsets[0],
            y_offset: self.offsets[1],
            z_offset: self.offsets[2],
            max_x: max[0],
            min_x: min[0],
            max_y: max[1],
            min_y: min[1],
            max_z: max[2],
            min_z: min[2],
            start_of_waveform_data_packet_record: Some(0),
            evlr: Some(las::raw::header::Evlr {
                start_of_first_evlr: patch.evlr_offset,
                number_of_evlrs: u32::from(self.copc.is_some()),
            }),
            large_file: Some(las::raw::header::LargeFile {
                number_of_point_records: self.points,
                number_of_points_by_return: by_return,
            }),
            ..Default::default()
        };
        header.write_to(&mut *w).map_err(std::io::Error::other)?;
        if let Some(copc) = &self.copc {
            let mut info = Vec::with_capacity(INFO_LEN as usize);
            for v in copc.center {
                info.extend(v.to_le_bytes());
            }
            info.extend(copc.halfsize.to_le_bytes());
            info.extend(copc.root_spacing.to_le_bytes());
            let root_page = if patch.evlr_offset == 0 {
                0
            } else {
                patch.evlr_offset + EVLR_HEADER_LEN
            };
            info.extend(root_page.to_le_bytes());
            info.extend((patch.hierarchy_entries * ENTRY_LEN).to_le_bytes());
            // GPS time range (no times here), then 11 reserved u64.
            info.extend(0f64.to_le_bytes());
            info.extend(0f64.to_le_bytes());
            info.resize(INFO_LEN as usize, 0);
            w.write_all(&vlr(COPC_USER_ID, INFO_RECORD_ID, "COPC info", info)?)?;
        }
        w.write_all(&vlr(
            laz::LazVlr::USER_ID,
            laz::LazVlr::RECORD_ID,
            "laz variable chunks",
            self.laz_bytes.clone(),
        )?)?;
        w.write_all(&vlr(
            WKT_USER_ID,
            WKT_RECORD_ID,
            "OGC coordinate system WKT",
            self.wkt.clone(),
        )?)?;
        w.write_all(&(patch.chunk_table_offset as i64).to_le_bytes())
    }
}

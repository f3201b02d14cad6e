//! Sequences: ordered frames on disk, loaded one at a time.

use std::path::{Path, PathBuf};

use crate::color_camera::{ColorCamera, register_to_depth};
use crate::error::{Error, Result};
use crate::frame::RgbdFrame;
use crate::image::{DepthEncoding, read_color, read_depth};
use crate::intrinsics::Intrinsics;
use crate::pose::Pose;

/// Where one frame lives on disk, and what is known about it without decoding it.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameRecord {
    /// Identifier within the sequence.
    pub id: String,
    /// Seconds, if known.
    pub timestamp: Option<f64>,
    /// Colour image file.
    pub color_path: PathBuf,
    /// Depth image file.
    pub depth_path: PathBuf,
    /// Camera-to-world pose, if known.
    pub world_from_camera: Option<Pose>,
}

/// How a layout relates the colour grid to the depth grid.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ColorRegistration {
    /// Colour and depth are stored registered at the same size; a mismatch is an error.
    SameSize,
    /// Colour is stored at another resolution and resampled (bilinear) onto the depth
    /// grid on load (ScanNet).
    ResampleToDepth,
    /// Colour is stored as a separate colour camera saw it and is reprojected onto the
    /// depth grid through each pixel's depth on load (7-Scenes; the registry's
    /// `color_camera`, see [`crate::color_camera`]).
    Reproject(ColorCamera),
}

/// An ordered RGB-D sequence whose frames are decoded only when asked for.
#[derive(Clone, Debug)]
pub struct Sequence {
    /// Name, unique within its dataset (e.g. `scene0000_00`, `redkitchen/seq-01`).
    pub name: String,
    /// The folder the sequence was read from.
    pub root: PathBuf,
    /// Intrinsics of the depth grid (and so of every loaded frame).
    pub intrinsics: Intrinsics,
    /// How raw depth becomes metres.
    pub depth_encoding: DepthEncoding,
    /// How colour is registered to depth.
    pub color_registration: ColorRegistration,
    /// The frames, in order.
    pub records: Vec<FrameRecord>,
    /// Frame pairs the layout itself defines (indices into `records`), if any.
    pub defined_pairs: Option<Vec<(usize, usize)>>,
    /// What the reader did that a user should know (frames dropped, and why).
    pub notes: Vec<String>,
}

impl Sequence {
    /// Builds a sequence, refusing an empty one and any frame file outside `root`
    /// ([`crate::containment`]).
    pub fn new(
        name: impl Into<String>,
        root: impl Into<PathBuf>,
        intrinsics: Intrinsics,
        depth_encoding: DepthEncoding,
        color_registration: ColorRegistration,
        records: Vec<FrameRecord>,
    ) -> Result<Self> {
        let root = root.into();
        if records.is_empty() {
            return Err(Error::invalid(&root, "sequence has no frames"));
        }
        intrinsics
            .validate()
            .map_err(|m| Error::invalid(&root, m.to_string()))?;
        let allowed = crate::containment::AllowedRoot::new(&root);
        for r in &records {
            allowed.check(&r.color_path)?;
            allowed.check(&r.depth_path)?;
        }
        Ok(Sequence {
            name: name.into(),
            root,
            intrinsics,
            depth_encoding,
            color_registration,
            records,
            defined_pairs: None,
            notes: Vec::new(),
        })
    }

    /// Records that the reader dropped `count` frames, and why (nothing when 0).
    pub fn note_dropped(&mut self, count: usize, why: &str) {
        if count > 0 {
            self.notes.push(format!("{count} frames dropped: {why}"));
        }
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.records.len()
    }

    /// Always false: an empty sequence cannot be built.
    pub fn is_empty(&self) -> bool {
        self.records.is_empty()
    }

    /// Camera-to-world poses of all frames, as far as known.
    pub fn poses(&self) -> Vec<Option<Pose>> {
        self.records.iter().map(|r| r.world_from_camera).collect()
    }

    /// Decodes frame `index`, checking that colour, depth and intrinsics agree.
    pub fn load(&self, index: usize) -> Result<RgbdFrame> {
        let record = self.records.get(index).ok_or_else(|| {
            Error::Lookup(format!(
                "{}: frame {index} out of range (sequence has {} frames)",
                self.name,
                self.records.len()
            ))
        })?;
        load_record(
            record,
            &self.intrinsics,
            &self.depth_encoding,
            self.color_registration,
        )
    }

    /// Index of the frame with identifier `id`; a numeric id also matches a
    /// zero-padded one (`7` finds `000007`).
    pub fn index_of(&self, id: &str) -> Option<usize> {
        self.records.iter().position(|r| r.id == id).or_else(|| {
            let n = id.parse::<u64>().ok()?;
            self.records
                .iter()
                .position(|r| r.id.parse::<u64>().ok() == Some(n))
        })
    }
}

/// Decodes one frame record.
pub fn load_record(
    record: &FrameRecord,
    intrinsics: &Intrinsics,
    encoding: &DepthEncoding,
    registration: ColorRegistration,
) -> Result<RgbdFrame> {
    let depth = read_depth(&record.depth_path, encoding)?;
    let mut color = read_color(&record.color_path)?;
    if (depth.width, depth.height) != (intrinsics.width, intrinsics.height) {
        return Err(Error::invalid(
            &record.depth_path,
            format!(
                "depth is {}x{} but the intrinsics are for {}x{}",
                depth.width, depth.height, intrinsics.width, intrinsics.height
            ),
        ));
    }
    let same_size = color.dimensions() == (depth.width, depth.height);
    match registration {
        ColorRegistration::Reproject(camera) => {
            color = register_to_depth(&color, &depth, intrinsics, &camera);
        }
        _ if same_size => {}
        ColorRegistration::SameSize => {
            return Err(Error::invalid(
                &record.color_path,
                format!(
                    "colour is {}x{} but its depth {} is {}x{}",
                    color.width(),
                    color.height(),
                    record.depth_path.display(),
                    depth.width,
                    depth.height
                ),
            ));
        }
        ColorRegistration::ResampleToDepth => {
            color = image::imageops::resize(
                &color,
                depth.width,
                depth.height,
                image::imageops::FilterType::Triangle,
            );
        }
    }
    Ok(RgbdFrame {
        id: record.id.clone(),
        timestamp: record.timestamp,
        color,
        depth,
        intrinsics: *intrinsics,
        world_from_camera: record.world_from_camera,
    })
}

/// Lists the files in `dir` whose extension is one of `extensions`, sorted by name.
pub(crate) fn list_files(dir: &Path, extensions: &[&str]) -> Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| Error::io(dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.is_file()
                && p.extension()
                    .and_then(|e| e.to_str())
                    .is_some_and(|e| extensions.iter().any(|x| x.eq_ignore_ascii_case(e)))
        })
        .collect();
    files.sort();
    Ok(files)
}

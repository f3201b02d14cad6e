//! Point clouds.

use nalgebra::{Point3, Vector3};

use crate::pose::Pose;

/// Points with optional per-point normals and colours (all `Vec`s the same length).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PointCloud {
    /// Positions, metres, in the frame the cloud is named for.
    pub positions: Vec<Point3<f32>>,
    /// Unit normals, if known.
    pub normals: Option<Vec<Vector3<f32>>>,
    /// 8-bit sRGB colours, if known.
    pub colors: Option<Vec<[u8; 3]>>,
}

impl PointCloud {
    /// A cloud of bare positions.
    pub fn from_positions(positions: Vec<Point3<f32>>) -> Self {
        PointCloud {
            positions,
            normals: None,
            colors: None,
        }
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// True when there are no points.
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// Writes the cloud as little-endian binary PLY (`x y z` floats, plus `red green
    /// blue` bytes when it has colours), atomically.
    pub fn write_ply(&self, path: &std::path::Path) -> crate::Result<()> {
        use std::io::Write;
        crate::io::atomic_write(path, |w| {
            write!(
                w,
                "ply\nformat binary_little_endian 1.0\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\n",
                self.positions.len()
            )?;
            if self.colors.is_some() {
                write!(
                    w,
                    "property uchar red\nproperty uchar green\nproperty uchar blue\n"
                )?;
            }
            writeln!(w, "end_header")?;
            for (i, p) in self.positions.iter().enumerate() {
                for c in [p.x, p.y, p.z] {
                    w.write_all(&c.to_le_bytes())?;
                }
                if let Some(colors) = &self.colors {
                    w.write_all(&colors[i])?;
                }
            }
            Ok(())
        })
    }

    /// The cloud with every point (and normal) moved by `a_from_b`, where `self` is in
    /// frame `b`; the result is in frame `a`.
    pub fn transformed(&self, a_from_b: &Pose) -> PointCloud {
        let positions = self
            .positions
            .iter()
            .map(|p| a_from_b.transform_point_f32(p))
            .collect();
        let rotation = a_from_b.rotation().cast::<f32>();
        let normals = self
            .normals
            .as_ref()
            .map(|ns| ns.iter().map(|n| rotation * n).collect());
        PointCloud {
            positions,
            normals,
            colors: self.colors.clone(),
        }
    }

    /// Positions as plain arrays (the form k-d trees take).
    pub fn position_arrays(&self) -> Vec<[f32; 3]> {
        self.positions.iter().map(|p| [p.x, p.y, p.z]).collect()
    }

    /// Axis-aligned bounds `(min, max)`, or `None` for an empty cloud.
    pub fn bounds(&self) -> Option<(Point3<f32>, Point3<f32>)> {
        let first = *self.positions.first()?;
        Some(
            self.positions
                .iter()
                .fold((first, first), |(lo, hi), p| (lo.inf(p), hi.sup(p))),
        )
    }

    /// Appends `other` (whose optional attributes must be present exactly when
    /// `self`'s are, or both clouds lose them).
    pub fn extend(&mut self, other: &PointCloud) {
        self.positions.extend_from_slice(&other.positions);
        self.normals = match (self.normals.take(), &other.normals) {
            (Some(mut a), Some(b)) => {
                a.extend_from_slice(b);
                Some(a)
            }
            _ => None,
        };
        self.colors = match (self.colors.take(), &other.colors) {
            (Some(mut a), Some(b)) => {
                a.extend_from_slice(b);
                Some(a)
            }
            _ => None,
        };
    }
}

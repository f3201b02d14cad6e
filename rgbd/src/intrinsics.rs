//! Pinhole camera intrinsics in the OpenCV convention.

use std::path::Path;

use nalgebra::{Matrix3, Point3};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result, read_text};

/// Pinhole intrinsics of a depth (and registered colour) image.
///
/// Pixel `(u, v)` (column, row; integers) has its centre at image coordinates `(u, v)`,
/// as in OpenCV: a camera-frame point `(x, y, z)` projects to `u = fx x / z + cx`,
/// `v = fy y / z + cy`. So a 640x480 image with a centred optical axis has
/// `cx = 319.5`, `cy = 239.5`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Intrinsics {
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point, x, pixels.
    pub cx: f64,
    /// Principal point, y, pixels.
    pub cy: f64,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
}

/// Why numbers describe no usable camera ([`Intrinsics::validate`] and
/// [`ColorCamera::validate`](crate::color_camera::ColorCamera::validate)).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum CameraError {
    /// A focal length or principal point is NaN or infinite.
    #[error("intrinsics must be finite, got {0:?}")]
    NotFinite(Intrinsics),
    /// A focal length of 0 or less.
    #[error("focal lengths must be positive, got fx={fx} fy={fy}")]
    FocalLength {
        /// Along x, pixels.
        fx: f64,
        /// Along y, pixels.
        fy: f64,
    },
    /// An image with no pixels.
    #[error("image size must be positive, got {width}x{height}")]
    EmptyImage {
        /// Pixels.
        width: u32,
        /// Pixels.
        height: u32,
    },
    /// A colour camera value (intrinsics or offset) that is NaN or infinite.
    #[error("colour camera values must be finite")]
    ColorNotFinite,
    /// A colour camera focal length of 0 or less.
    #[error("colour camera focal lengths must be positive, got fx = {fx}, fy = {fy}")]
    ColorFocalLength {
        /// Along x, colour pixels.
        fx: f64,
        /// Along y, colour pixels.
        fy: f64,
    },
}

impl Intrinsics {
    /// The PrimeSense / Kinect v1 default that Open3D and TUM's ROS driver use for 640x480.
    pub const PRIMESENSE_640X480: Intrinsics = Intrinsics {
        fx: 525.0,
        fy: 525.0,
        cx: 319.5,
        cy: 239.5,
        width: 640,
        height: 480,
    };

    /// Checks that the values describe a usable camera.
    pub fn validate(&self) -> std::result::Result<(), CameraError> {
        let finite = [self.fx, self.fy, self.cx, self.cy]
            .iter()
            .all(|v| v.is_finite());
        if !finite {
            return Err(CameraError::NotFinite(*self));
        }
        if self.fx <= 0.0 || self.fy <= 0.0 {
            return Err(CameraError::FocalLength {
                fx: self.fx,
                fy: self.fy,
            });
        }
        if self.width == 0 || self.height == 0 {
            return Err(CameraError::EmptyImage {
                width: self.width,
                height: self.height,
            });
        }
        Ok(())
    }

    /// The 3x3 camera matrix K.
    pub fn k_matrix(&self) -> Matrix3<f64> {
        Matrix3::new(
            self.fx, 0.0, self.cx, //
            0.0, self.fy, self.cy, //
            0.0, 0.0, 1.0,
        )
    }

    /// The camera-frame point seen at pixel coordinates `(u, v)` with z-depth `depth_m`.
    #[inline]
    pub fn backproject(&self, u: f64, v: f64, depth_m: f64) -> Point3<f64> {
        Point3::new(
            (u - self.cx) * depth_m / self.fx,
            (v - self.cy) * depth_m / self.fy,
            depth_m,
        )
    }

    /// Pixel coordinates of a camera-frame point, or `None` behind the camera.
    #[inline]
    pub fn project(&self, p: &Point3<f64>) -> Option<(f64, f64)> {
        (p.z > 0.0).then(|| (self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy))
    }

    /// Intrinsics of the image after cropping the rectangle starting at `(left, top)`.
    pub fn cropped(&self, left: u32, top: u32, width: u32, height: u32) -> Intrinsics {
        Intrinsics {
            cx: self.cx - f64::from(left),
            cy: self.cy - f64::from(top),
            width,
            height,
            ..*self
        }
    }

    /// Intrinsics of the image resampled to `width` x `height` (pixel areas scaled, so
    /// pixel centres map as `c' = (c + 0.5) s - 0.5`).
    pub fn resized(&self, width: u32, height: u32) -> Intrinsics {
        let sx = f64::from(width) / f64::from(self.width);
        let sy = f64::from(height) / f64::from(self.height);
        Intrinsics {
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: (self.cx + 0.5) * sx - 0.5,
            cy: (self.cy + 0.5) * sy - 0.5,
            width,
            height,
        }
    }

    /// Reads the `fx fy cx cy width height [depth_scale]` one-line file of the simple
    /// layout. Returns the intrinsics and the depth scale, if the file gives one.
    pub fn read_simple(path: &Path) -> Result<(Intrinsics, Option<f64>)> {
        let text = read_text(path)?;
        let (line_no, line) = text
            .lines()
            .enumerate()
            .find(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'))
            .ok_or_else(|| Error::parse(path, 1, "empty intrinsics file"))?;
        let line_no = line_no + 1;
        let fields: Vec<&str> = line.split_whitespace().collect();
        if fields.len() != 6 && fields.len() != 7 {
            return Err(Error::parse(
                path,
                line_no,
                format!(
                    "expected `fx fy cx cy width height [depth_scale]`, got {} fields",
                    fields.len()
                ),
            ));
        }
        let num = |i: usize, name: &str| -> Result<f64> {
            fields[i].parse::<f64>().map_err(|_| {
                Error::parse(
                    path,
                    line_no,
                    format!("{name}: not a number: {:?}", fields[i]),
                )
            })
        };
        let int = |i: usize, name: &str| -> Result<u32> {
            fields[i].parse::<u32>().map_err(|_| {
                Error::parse(
                    path,
                    line_no,
                    format!("{name}: not a positive integer: {:?}", fields[i]),
                )
            })
        };
        let k = Intrinsics {
            fx: num(0, "fx")?,
            fy: num(1, "fy")?,
            cx: num(2, "cx")?,
            cy: num(3, "cy")?,
            width: int(4, "width")?,
            height: int(5, "height")?,
        };
        k.validate()
            .map_err(|m| Error::parse(path, line_no, m.to_string()))?;
        let scale = if fields.len() == 7 {
            Some(num(6, "depth_scale")?)
        } else {
            None
        };
        Ok((k, scale))
    }

    /// Reads a 3x3 (or the top-left of a 4x4) whitespace-separated camera matrix, as in
    /// 7-Scenes / 3DMatch `camera-intrinsics.txt` and ScanNet `intrinsic_*.txt`. The
    /// image size is not in such files and is passed in.
    pub fn read_matrix(path: &Path, width: u32, height: u32) -> Result<Intrinsics> {
        let m = crate::formats::text::read_matrix_rows(path)?;
        if m.len() < 3 || m.iter().take(3).any(|r| r.len() < 3) {
            return Err(Error::parse(path, 1, "expected a 3x3 or 4x4 camera matrix"));
        }
        let k = Intrinsics {
            fx: m[0][0],
            fy: m[1][1],
            cx: m[0][2],
            cy: m[1][2],
            width,
            height,
        };
        k.validate()
            .map_err(|m| Error::invalid(path, m.to_string()))?;
        Ok(k)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn project_inverts_backproject() {
        let k = Intrinsics::PRIMESENSE_640X480;
        let p = k.backproject(100.0, 400.0, 2.5);
        let (u, v) = k.project(&p).unwrap();
        assert!((u - 100.0).abs() < 1e-12 && (v - 400.0).abs() < 1e-12);
        assert!(k.project(&Point3::new(0.0, 0.0, -1.0)).is_none());
    }

    #[test]
    fn resizing_keeps_the_centred_principal_point_centred() {
        let k = Intrinsics::PRIMESENSE_640X480.resized(160, 120);
        assert_eq!((k.cx, k.cy), (79.5, 59.5));
        assert_eq!((k.fx, k.fy), (131.25, 131.25));
    }

    #[test]
    fn bad_values_are_rejected() {
        let mut k = Intrinsics::PRIMESENSE_640X480;
        k.fx = f64::NAN;
        assert!(k.validate().is_err());
        k.fx = -1.0;
        assert!(k.validate().is_err());
    }
}

//! Synthetic RGB-D sequences with exact ground truth, computed analytically: a camera
//! moving inside a textured box room. For tests, examples and smoke runs that need
//! data without files.

use nalgebra::{Point3, UnitQuaternion, Vector3};

use crate::frame::RgbdFrame;
use crate::image::{ColorImage, DepthImage};
use crate::intrinsics::Intrinsics;
use crate::pose::Pose;

/// Half-extents of the room, metres (an 8 x 6 x 3 m box centred at the origin).
pub const ROOM_HALF_EXTENTS_M: [f64; 3] = [4.0, 3.0, 1.5];

/// Boxes (min, max corners) standing in the room, so that every view constrains all
/// six degrees of freedom (walls alone leave translations along them free).
const BLOCKS: [([f64; 3], [f64; 3]); 6] = [
    ([2.6, -0.9, -1.5], [3.4, -0.1, -0.3]),
    ([2.2, 1.2, -1.5], [3.0, 2.2, 0.4]),
    ([-3.3, -1.0, -1.5], [-2.5, 0.3, 0.0]),
    ([-1.0, 1.9, -1.5], [0.4, 2.6, -0.6]),
    ([-0.5, -2.6, -1.5], [0.9, -1.8, 0.2]),
    ([0.8, -0.5, 0.6], [1.6, 1.5, 1.5]),
];

/// Frame `index` of a smooth synthetic trajectory: the camera circles the room centre,
/// looking roughly outward at the walls, `step_deg` of yaw and a little bob per frame.
/// Depth is exact z-depth rounded to the millimetre (so it survives 16-bit PNG exactly);
/// colour is a procedural texture of world position.
pub fn room_frame(index: usize, intrinsics: &Intrinsics, step_deg: f64) -> RgbdFrame {
    let mut frame = room_view(&room_pose(index, step_deg), intrinsics);
    frame.id = format!("{index:06}");
    frame.timestamp = Some(index as f64 / 30.0);
    frame
}

/// The room seen by a camera at `world_from_camera`: exact z-depth rounded to the
/// millimetre and the procedural texture of world position (id `view`, no timestamp).
pub fn room_view(world_from_camera: &Pose, intrinsics: &Intrinsics) -> RgbdFrame {
    let (w, h) = (intrinsics.width, intrinsics.height);
    let mut depth = DepthImage::zeros(w, h);
    let mut color = ColorImage::new(w, h);
    let origin = Point3::from(world_from_camera.translation());
    let rotation = world_from_camera.rotation();
    for v in 0..h {
        for u in 0..w {
            let ray_cam = Vector3::new(
                (f64::from(u) - intrinsics.cx) / intrinsics.fx,
                (f64::from(v) - intrinsics.cy) / intrinsics.fy,
                1.0,
            );
            let dir = rotation * ray_cam;
            let Some(t) = trace(&origin, &dir) else {
                continue;
            };
            // t is along a ray whose camera-frame z component is 1, so t is z-depth.
            let z_mm = (t * 1000.0).round();
            depth.set(u, v, (z_mm / 1000.0) as f32);
            let p = origin + dir * t;
            color.put_pixel(u, v, image::Rgb(texture(&p)));
        }
    }
    RgbdFrame {
        id: "view".into(),
        timestamp: None,
        color,
        depth,
        intrinsics: *intrinsics,
        world_from_camera: Some(*world_from_camera),
    }
}

/// The pose of [`room_frame`] `index`.
pub fn room_pose(index: usize, step_deg: f64) -> Pose {
    let i = index as f64;
    let yaw = (i * step_deg).to_radians();
    let position = Vector3::new(
        0.6 * (0.7 * yaw).cos(),
        0.4 * (0.5 * yaw).sin(),
        0.15 * (1.3 * yaw).sin(),
    );
    // OpenCV camera looking along +z; turn it so it looks horizontally (world z is up):
    // camera z -> world direction (cos yaw, sin yaw, 0), camera y (down) -> world -z.
    let forward = Vector3::new(yaw.cos(), yaw.sin(), -0.1 * (0.9 * yaw).cos());
    let down = -Vector3::z();
    let right = down.cross(&forward).normalize();
    let down = forward.cross(&right).normalize();
    let m = nalgebra::Matrix3::from_columns(&[right, down, forward.normalize()]);
    let r = UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(m));
    Pose::from_parts(r, position)
}

fn trace(o: &Point3<f64>, d: &Vector3<f64>) -> Option<f64> {
    // Exit distance from inside the room box.
    let mut t_room = f64::INFINITY;
    for a in 0..3 {
        if d[a].abs() > 1e-12 {
            let bound = if d[a] > 0.0 {
                ROOM_HALF_EXTENTS_M[a]
            } else {
                -ROOM_HALF_EXTENTS_M[a]
            };
            t_room = t_room.min((bound - o[a]) / d[a]);
        }
    }
    let t = BLOCKS
        .iter()
        .filter_map(|(lo, hi)| box_entry(o, d, lo, hi))
        .fold(t_room, f64::min);
    (t.is_finite() && t > 0.0).then_some(t)
}

/// Entry distance of a ray starting outside the box `[lo, hi]`, if it hits it.
fn box_entry(o: &Point3<f64>, d: &Vector3<f64>, lo: &[f64; 3], hi: &[f64; 3]) -> Option<f64> {
    let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
    for a in 0..3 {
        if d[a].abs() < 1e-12 {
            if o[a] < lo[a] || o[a] > hi[a] {
                return None;
            }
            continue;
        }
        let (ta, tb) = ((lo[a] - o[a]) / d[a], (hi[a] - o[a]) / d[a]);
        t0 = t0.max(ta.min(tb));
        t1 = t1.min(ta.max(tb));
    }
    (t0 <= t1 && t0 > 0.0).then_some(t0)
}

fn texture(p: &Point3<f64>) -> [u8; 3] {
    let f = |x: f64, s: f64| ((x * s).sin() * 0.5 + 0.5) * 255.0;
    let checker = ((p.x * 2.0).floor() + (p.y * 2.0).floor() + (p.z * 2.0).floor()) as i64 & 1;
    let base = if checker == 0 { 0.35 } else { 1.0 };
    [
        (f(p.x + p.z, 5.0) * base) as u8,
        (f(p.y - p.z, 7.0) * base) as u8,
        (f(p.x * 0.5 + p.y, 3.0) * base) as u8,
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_is_consistent_across_frames_under_the_true_poses() {
        let k = Intrinsics::PRIMESENSE_640X480.resized(160, 120);
        let a = room_frame(0, &k, 2.0);
        let b = room_frame(5, &k, 2.0);
        assert!(a.depth.valid_count() == 160 * 120);
        let world_a = a.point_cloud().transformed(&a.world_from_camera.unwrap());
        let cam_b_from_world = b.world_from_camera.unwrap().inverse();
        // Every point of a that projects into b lies on b's depth surface (or behind an
        // occluder); most agree to the millimetre rounding.
        let mut agree = 0;
        let mut seen = 0;
        for p in &world_a.positions {
            let q = cam_b_from_world.transform_point(&p.cast());
            let Some((u, v)) = k.project(&q) else {
                continue;
            };
            let (u, v) = (u.round(), v.round());
            if u < 0.0 || v < 0.0 || u >= 160.0 || v >= 120.0 {
                continue;
            }
            seen += 1;
            if (f64::from(b.depth.get(u as u32, v as u32)) - q.z).abs() < 0.03 {
                agree += 1;
            }
        }
        assert!(
            seen > 5000 && agree as f64 > 0.95 * seen as f64,
            "{agree}/{seen}"
        );
    }
}

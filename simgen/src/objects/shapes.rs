//! Mesh primitives with shading normals and UVs, in object space (z up): boxes,
//! cylinders, surfaces of revolution, ellipsoids and tori, and an accumulator that
//! places them into one part.

use nalgebra::{Matrix4, Vector3, Vector4};
use render::accel::TriangleMesh;
use render::scene::ShadedMesh;

/// Appends `other` transformed by `m` to `out` (normals by the inverse transpose).
pub fn append(out: &mut ShadedMesh, other: &ShadedMesh, m: &Matrix4<f64>) {
    let base = out.mesh.positions.len() as u32;
    let linear = m.fixed_view::<3, 3>(0, 0).into_owned();
    let nm = linear.try_inverse().map_or(linear, |i| i.transpose());
    let flip = linear.determinant() < 0.0;
    for (i, p) in other.mesh.positions.iter().enumerate() {
        let q = m * Vector4::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]), 1.0);
        out.mesh
            .positions
            .push([q.x as f32, q.y as f32, q.z as f32]);
        let n = other.normals.get(i).map_or([0.0; 3], |n| {
            let v = nm * Vector3::new(f64::from(n[0]), f64::from(n[1]), f64::from(n[2]));
            let v = v.normalize();
            [v.x as f32, v.y as f32, v.z as f32]
        });
        out.normals.push(n);
        out.uvs.push(other.uvs.get(i).copied().unwrap_or([0.0; 2]));
    }
    out.mesh
        .triangles
        .extend(other.mesh.triangles.iter().map(|t| {
            let t = if flip { [t[0], t[2], t[1]] } else { *t };
            t.map(|k| k + base)
        }));
}

/// `translate(c) * scale(s)`.
pub fn place(centre: [f64; 3], scale: [f64; 3]) -> Matrix4<f64> {
    Matrix4::new_translation(&Vector3::from(centre))
        * Matrix4::from_diagonal(&Vector4::new(scale[0], scale[1], scale[2], 1.0))
}

/// An axis-aligned box of full size `size` centred at `centre`, flat-shaded, each face
/// with UVs spanning its size in metres (so textures tile at a fixed density).
pub fn cuboid(size: [f64; 3], centre: [f64; 3]) -> ShadedMesh {
    let mut m = ShadedMesh::default();
    let h = size.map(|s| s / 2.0);
    // (normal axis, sign): the two tangent axes follow.
    for axis in 0..3 {
        for sign in [-1.0f64, 1.0] {
            let (a, b) = ((axis + 1) % 3, (axis + 2) % 3);
            let base = m.mesh.positions.len() as u32;
            for (du, dv) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
                let mut p = [0.0f64; 3];
                p[axis] = centre[axis] + sign * h[axis];
                p[a] = centre[a] + du * h[a];
                p[b] = centre[b] + dv * h[b];
                m.mesh.positions.push(p.map(|x| x as f32));
                let mut n = [0.0f32; 3];
                n[axis] = sign as f32;
                m.normals.push(n);
                m.uvs
                    .push([((du + 1.0) * h[a]) as f32, ((dv + 1.0) * h[b]) as f32]);
            }
            let q = [base, base + 1, base + 2, base + 3];
            // Counter-clockwise seen from outside.
            if sign > 0.0 {
                m.mesh.triangles.push([q[0], q[1], q[2]]);
                m.mesh.triangles.push([q[0], q[2], q[3]]);
            } else {
                m.mesh.triangles.push([q[0], q[2], q[1]]);
                m.mesh.triangles.push([q[0], q[3], q[2]]);
            }
        }
    }
    m
}

/// A surface of revolution about z through the `(radius, z)` profile points (bottom
/// to top), smooth-shaded, with `u` around and `v` along the profile.
pub fn lathe(profile: &[(f64, f64)], segments: u32) -> ShadedMesh {
    let mut m = ShadedMesh::default();
    let rings = profile.len();
    for (j, &(r, z)) in profile.iter().enumerate() {
        // Profile tangent by central differences; the outward normal is perpendicular.
        let (r0, z0) = profile[j.saturating_sub(1)];
        let (r1, z1) = profile[(j + 1).min(rings - 1)];
        let (dr, dz) = (r1 - r0, z1 - z0);
        let len = (dr * dr + dz * dz).sqrt().max(1e-12);
        let (nr, nz) = (dz / len, -dr / len);
        for s in 0..=segments {
            let phi = 2.0 * std::f64::consts::PI * f64::from(s) / f64::from(segments);
            let (c, sn) = (phi.cos(), phi.sin());
            m.mesh
                .positions
                .push([(r * c) as f32, (r * sn) as f32, z as f32]);
            m.normals
                .push([(nr * c) as f32, (nr * sn) as f32, nz as f32]);
            m.uvs.push([
                f64::from(s) as f32 / segments as f32,
                j as f32 / (rings - 1).max(1) as f32,
            ]);
        }
    }
    let w = segments + 1;
    for j in 0..rings as u32 - 1 {
        for s in 0..segments {
            let (a, b, c, d) = (
                j * w + s,
                j * w + s + 1,
                (j + 1) * w + s + 1,
                (j + 1) * w + s,
            );
            m.mesh.triangles.push([a, b, c]);
            m.mesh.triangles.push([a, c, d]);
        }
    }
    m
}

/// A closed cylinder of `radius` and `height` standing on z = 0 (smooth side, flat caps).
pub fn cylinder(radius: f64, height: f64, segments: u32) -> ShadedMesh {
    let mut m = lathe(&[(radius, 0.0), (radius, height)], segments);
    for (z, up) in [(0.0, false), (height, true)] {
        let cap = disc(radius, segments, up);
        append(&mut m, &cap, &place([0.0, 0.0, z], [1.0; 3]));
    }
    m
}

/// A flat disc of `radius` in z = 0 facing +z (`up`) or -z.
pub fn disc(radius: f64, segments: u32, up: bool) -> ShadedMesh {
    let mut m = ShadedMesh::default();
    let n = if up {
        [0.0, 0.0, 1.0]
    } else {
        [0.0, 0.0, -1.0]
    };
    m.mesh.positions.push([0.0; 3]);
    m.normals.push(n);
    m.uvs.push([0.5, 0.5]);
    for s in 0..segments {
        let phi = 2.0 * std::f64::consts::PI * f64::from(s) / f64::from(segments);
        m.mesh.positions.push([
            (radius * phi.cos()) as f32,
            (radius * phi.sin()) as f32,
            0.0,
        ]);
        m.normals.push(n);
        m.uvs.push([
            (0.5 + 0.5 * phi.cos()) as f32,
            (0.5 + 0.5 * phi.sin()) as f32,
        ]);
    }
    for s in 0..segments {
        let (a, b) = (1 + s, 1 + (s + 1) % segments);
        m.mesh
            .triangles
            .push(if up { [0, a, b] } else { [0, b, a] });
    }
    m
}

/// An ellipsoid of semi-axes `radii` centred at `centre`.
pub fn ellipsoid(radii: [f64; 3], centre: [f64; 3]) -> ShadedMesh {
    let unit = render::primitives::smooth_sphere(12, 24);
    let mut m = ShadedMesh::default();
    append(&mut m, &unit, &place(centre, radii));
    m
}

/// A torus about z: tube radius `minor` around a circle of radius `major`.
pub fn torus(major: f64, minor: f64, segments: u32, sides: u32) -> ShadedMesh {
    let mut m = ShadedMesh::default();
    for i in 0..=segments {
        let phi = 2.0 * std::f64::consts::PI * f64::from(i) / f64::from(segments);
        for j in 0..=sides {
            let theta = 2.0 * std::f64::consts::PI * f64::from(j) / f64::from(sides);
            let n = [
                theta.cos() * phi.cos(),
                theta.cos() * phi.sin(),
                theta.sin(),
            ];
            let r = major + minor * theta.cos();
            m.mesh.positions.push([
                (r * phi.cos()) as f32,
                (r * phi.sin()) as f32,
                (minor * theta.sin()) as f32,
            ]);
            m.normals.push(n.map(|x| x as f32));
            m.uvs
                .push([i as f32 / segments as f32, j as f32 / sides as f32]);
        }
    }
    let w = sides + 1;
    for i in 0..segments {
        for j in 0..sides {
            let (a, b, c, d) = (
                i * w + j,
                (i + 1) * w + j,
                (i + 1) * w + j + 1,
                i * w + j + 1,
            );
            m.mesh.triangles.push([a, b, c]);
            m.mesh.triangles.push([a, c, d]);
        }
    }
    m
}

/// The axis-aligned bounds of a mesh (`None` when it has no vertices).
pub fn bounds(mesh: &TriangleMesh) -> Option<([f64; 3], [f64; 3])> {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in &mesh.positions {
        for k in 0..3 {
            lo[k] = lo[k].min(f64::from(p[k]));
            hi[k] = hi[k].max(f64::from(p[k]));
        }
    }
    (!mesh.positions.is_empty()).then_some((lo, hi))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Signed volume by the divergence theorem: positive when every face winds
    /// counter-clockwise seen from outside.
    fn volume(m: &ShadedMesh) -> f64 {
        (0..m.mesh.triangles.len())
            .map(|i| {
                let [a, b, c] = m
                    .mesh
                    .corners(i)
                    .map(|p| Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])));
                a.dot(&b.cross(&c)) / 6.0
            })
            .sum()
    }

    #[test]
    fn primitives_are_closed_outward_and_have_the_analytic_volume() {
        let b = cuboid([1.0, 2.0, 3.0], [0.5, 0.0, 0.0]);
        assert!((volume(&b) - 6.0).abs() < 1e-9);
        let c = cylinder(0.5, 2.0, 256);
        assert!((volume(&c) - std::f64::consts::PI * 0.25 * 2.0).abs() < 1e-3);
        let t = torus(1.0, 0.25, 128, 64);
        let expected = 2.0 * std::f64::consts::PI.powi(2) * 1.0 * 0.0625;
        assert!((volume(&t) - expected).abs() < 0.01 * expected);
        // Shading normals point outwards: along the centroid-to-vertex direction on average.
        for v in 0..c.mesh.positions.len() {
            let p = c.mesh.positions[v];
            let n = c.normals[v];
            let outward = Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]) - 1.0);
            assert!(
                outward.dot(&Vector3::new(
                    f64::from(n[0]),
                    f64::from(n[1]),
                    f64::from(n[2])
                )) >= -1e-6
            );
        }
        let mirrored = {
            let mut m = ShadedMesh::default();
            append(&mut m, &b, &place([0.0; 3], [-1.0, 1.0, 1.0]));
            m
        };
        assert!(
            (volume(&mirrored) - 6.0).abs() < 1e-9,
            "mirroring keeps faces outward"
        );
        assert_eq!(bounds(&b.mesh), Some(([0.0, -1.0, -1.5], [1.0, 1.0, 1.5])));
    }
}

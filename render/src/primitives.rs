//! Unit meshes the scenes are built from: a UV sphere (flat or smooth-shaded) and a
//! subdivided cube, each facing outwards.

use nalgebra::Vector3;

use crate::accel::TriangleMesh;
use crate::scene::ShadedMesh;

/// Flips every triangle whose geometric normal `(v1 - v0) x (v2 - v0)` points towards
/// the origin, so a convex mesh centred there faces outwards.
fn orient_outward(mut m: TriangleMesh) -> TriangleMesh {
    for i in 0..m.triangles.len() {
        let [a, b, c] = m
            .corners(i)
            .map(|p| Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])));
        if (b - a).cross(&(c - a)).dot(&((a + b + c) / 3.0)) < 0.0 {
            m.triangles[i].swap(1, 2);
        }
    }
    m
}

/// A UV sphere of `rings` x `segments` quads (2 triangles each), unit radius, facing
/// outwards (the pole rows hold zero-area triangles).
pub fn uv_sphere(rings: u32, segments: u32) -> TriangleMesh {
    let mut m = TriangleMesh::default();
    for r in 0..=rings {
        let theta = std::f64::consts::PI * f64::from(r) / f64::from(rings);
        for s in 0..segments {
            let phi = 2.0 * std::f64::consts::PI * f64::from(s) / f64::from(segments);
            m.positions.push([
                (theta.sin() * phi.cos()) as f32,
                (theta.sin() * phi.sin()) as f32,
                theta.cos() as f32,
            ]);
        }
    }
    for r in 0..rings {
        for s in 0..segments {
            let i = |r: u32, s: u32| r * segments + s % segments;
            let (a, b, c, d) = (i(r, s), i(r, s + 1), i(r + 1, s + 1), i(r + 1, s));
            m.triangles.push([a, b, c]);
            m.triangles.push([a, c, d]);
        }
    }
    orient_outward(m)
}

/// A cube `[-1, 1]³` with each face split into `n` x `n` quads, facing outwards.
pub fn subdivided_cube(n: u32) -> TriangleMesh {
    let mut m = TriangleMesh::default();
    for axis in 0..3 {
        for sign in [-1.0f32, 1.0] {
            let base = m.positions.len() as u32;
            for i in 0..=n {
                for j in 0..=n {
                    let (a, b) = (
                        -1.0 + 2.0 * i as f32 / n as f32,
                        -1.0 + 2.0 * j as f32 / n as f32,
                    );
                    let mut p = [0.0f32; 3];
                    p[axis] = sign;
                    p[(axis + 1) % 3] = a;
                    p[(axis + 2) % 3] = b;
                    m.positions.push(p);
                }
            }
            for i in 0..n {
                for j in 0..n {
                    let k = |i: u32, j: u32| base + i * (n + 1) + j;
                    m.triangles.push([k(i, j), k(i + 1, j), k(i + 1, j + 1)]);
                    m.triangles.push([k(i, j), k(i + 1, j + 1), k(i, j + 1)]);
                }
            }
        }
    }
    orient_outward(m)
}

/// A unit UV sphere with smooth vertex normals and spherical UVs.
pub fn smooth_sphere(rings: u32, segments: u32) -> ShadedMesh {
    let mesh = uv_sphere(rings, segments);
    let normals = mesh.positions.clone();
    let uvs = mesh
        .positions
        .iter()
        .map(|p| {
            let u = f64::from(p[1]).atan2(f64::from(p[0])) / (2.0 * std::f64::consts::PI);
            let v = f64::from(p[2]).clamp(-1.0, 1.0).acos() / std::f64::consts::PI;
            [(u + 0.5) as f32, v as f32]
        })
        .collect();
    ShadedMesh { mesh, normals, uvs }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shapes_face_outwards() {
        for m in [uv_sphere(8, 16), subdivided_cube(3)] {
            for i in 0..m.triangles.len() {
                let [a, b, c] = m
                    .corners(i)
                    .map(|p| Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])));
                assert!(
                    (b - a).cross(&(c - a)).dot(&(a + b + c)) >= 0.0,
                    "triangle {i}"
                );
            }
        }
    }

    #[test]
    fn sizes_match_the_benchmark_scene() {
        assert_eq!(uv_sphere(25, 50).triangles.len(), 2500);
        assert_eq!(subdivided_cube(14).triangles.len(), 2352);
        let s = smooth_sphere(4, 8);
        assert_eq!(s.normals.len(), s.mesh.positions.len());
        assert_eq!(s.uvs.len(), s.mesh.positions.len());
    }
}

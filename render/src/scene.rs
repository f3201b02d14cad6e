//! The scene description the integrator renders: one world-space triangle mesh with
//! optional per-vertex shading normals and UVs, a material and an instance id per
//! triangle, emissive triangles (rectangle and tessellated sphere area lights), image
//! textures, and a constant or image environment.
//!
//! Meshes are instanced by flattening: [`Scene::add_instance`] transforms a mesh's
//! vertices and normals (inverse transpose) into world space. Bad geometry never
//! reaches the ray casters: triangles with a non-finite vertex are skipped and counted
//! in [`Scene::skipped_triangles`]; non-finite or zero normals fall back to the
//! geometric normal, non-finite UVs to (0, 0). Zero-area triangles are kept (no backend
//! hits them).

use nalgebra::{Matrix3, Matrix4, Vector3};

use crate::accel::{MeshError, TriangleMesh};
use crate::materials::{Bsdf, ParameterError, RoughConductor, RoughPlastic};
use crate::texture::Texture;

/// A surface material: a BSDF, its base colour (a constant, optionally multiplied by
/// an image texture) and an optional alpha cut-out map.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Material {
    /// How light reflects.
    pub bsdf: Bsdf,
    /// Linear RGB base colour in [0, 1]: the diffuse albedo, the plastic's diffuse
    /// colour, or the conductor's reflectance.
    pub color: [f32; 3],
    /// Texture (index into [`Scene::textures`]) multiplying `color`.
    pub color_map: Option<u32>,
    /// Texture whose alpha channel cuts the surface out where it is below 0.5.
    pub alpha_map: Option<u32>,
}

impl Material {
    /// A Lambertian material.
    pub fn diffuse(color: [f32; 3]) -> Self {
        Material {
            bsdf: Bsdf::Diffuse,
            color,
            color_map: None,
            alpha_map: None,
        }
    }

    /// A GGX rough conductor of reflectance `color`.
    pub fn conductor(color: [f32; 3], alpha: f32) -> Self {
        Material {
            bsdf: Bsdf::RoughConductor(RoughConductor { alpha }),
            ..Material::diffuse(color)
        }
    }

    /// A rough plastic (coating IOR 1.5) with diffuse colour `color`.
    pub fn plastic(color: [f32; 3], alpha: f32) -> Self {
        Material {
            bsdf: Bsdf::RoughPlastic(RoughPlastic { alpha, ior: 1.5 }),
            ..Material::diffuse(color)
        }
    }

    /// This material with its colour multiplied by texture `texture`.
    pub fn with_color_map(self, texture: u32) -> Self {
        Material {
            color_map: Some(texture),
            ..self
        }
    }

    /// This material cut out by the alpha channel of texture `texture`.
    pub fn with_alpha_map(self, texture: u32) -> Self {
        Material {
            alpha_map: Some(texture),
            ..self
        }
    }

    /// The base colour at texture coordinates `uv`.
    pub fn color_at(&self, textures: &[Texture], uv: [f32; 2]) -> [f32; 3] {
        match self.color_map {
            None => self.color,
            Some(t) => {
                let c = textures[t as usize].sample(uv);
                [0, 1, 2].map(|k| self.color[k] * c[k])
            }
        }
    }

    /// Hints the CPU to fetch what [`Material::color_at`] reads at `uv`.
    #[inline]
    pub fn prefetch_color(&self, textures: &[Texture], uv: [f32; 2]) {
        if let Some(t) = self.color_map {
            textures[t as usize].prefetch(uv);
        }
    }

    /// Whether the surface is present (not cut out) at `uv`.
    pub fn is_opaque_at(&self, textures: &[Texture], uv: [f32; 2]) -> bool {
        self.alpha_map
            .is_none_or(|t| textures[t as usize].sample(uv)[3] >= 0.5)
    }
}

/// An image environment in Mitsuba's `envmap` convention: a latitude-longitude image
/// where, for a direction `d` in the environment's frame (y up), `u = atan2(d.x, -d.z)
/// / 2 pi` and `v = acos(d.y) / pi`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EnvironmentMap {
    /// Index into [`Scene::textures`] (linear RGB).
    pub texture: u32,
    /// Rotation from world to environment frame.
    pub env_from_world: Matrix3<f64>,
}

/// A mesh with optional per-vertex shading normals and texture coordinates.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ShadedMesh {
    /// Positions and triangles.
    pub mesh: TriangleMesh,
    /// Per-vertex normals (empty: geometric normals).
    pub normals: Vec<[f32; 3]>,
    /// Per-vertex UVs (empty: all (0, 0)).
    pub uvs: Vec<[f32; 2]>,
}

impl From<TriangleMesh> for ShadedMesh {
    fn from(mesh: TriangleMesh) -> Self {
        ShadedMesh {
            mesh,
            normals: Vec::new(),
            uvs: Vec::new(),
        }
    }
}

/// A renderable scene.
#[derive(Clone, Debug, Default)]
pub struct Scene {
    /// All geometry, world space.
    pub mesh: TriangleMesh,
    /// Unit shading normal per vertex of `mesh`; `[0, 0, 0]` means "use the geometric
    /// normal".
    pub normals: Vec<[f32; 3]>,
    /// Texture coordinates per vertex of `mesh`.
    pub uvs: Vec<[f32; 2]>,
    /// Material index of each triangle.
    pub material_of: Vec<u32>,
    /// Instance (object) id of each triangle; 0 is reserved for "nothing".
    pub instance_of: Vec<u32>,
    /// Emitted linear RGB radiance of each triangle (zero for non-emitters), on the
    /// side its geometric normal `(v1 - v0) x (v2 - v0)` points to.
    pub emission_of: Vec<[f32; 3]>,
    /// The materials.
    pub materials: Vec<Material>,
    /// The textures materials and the environment refer to.
    pub textures: Vec<Texture>,
    /// Radiance arriving from every direction that hits nothing (linear RGB); with an
    /// environment map it scales the map.
    pub environment: [f32; 3],
    /// An optional image environment.
    pub environment_map: Option<EnvironmentMap>,
    /// Triangles dropped by [`Scene::add_instance`] for non-finite vertices.
    pub skipped_triangles: usize,
}

/// What [`Scene::validate`] found wrong.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum SceneError {
    /// A per-triangle table (material, instance, emission) of another length.
    #[error("per-triangle tables do not match the triangle count")]
    TriangleTables,
    /// The normals or UVs do not match the vertices.
    #[error("per-vertex normals or UVs do not match the vertex count")]
    VertexTables,
    /// A triangle names a material that does not exist.
    #[error("triangle {triangle} names material {material} of {materials}")]
    MaterialIndex {
        /// The triangle.
        triangle: usize,
        /// The material it names.
        material: u32,
        /// How many materials there are.
        materials: usize,
    },
    /// A negative or non-finite emission.
    #[error("triangle {triangle} has invalid emission {emission:?}")]
    Emission {
        /// The triangle.
        triangle: usize,
        /// Its emitted radiance.
        emission: [f32; 3],
    },
    /// A negative or non-finite environment radiance.
    #[error("invalid environment {0:?}")]
    Environment([f32; 3]),
    /// The environment map names a texture that does not exist.
    #[error("the environment names texture {0}")]
    EnvironmentTexture(u32),
    /// A base colour outside [0, 1].
    #[error("material {material} has colour {color:?} outside [0, 1]")]
    Color {
        /// The material.
        material: usize,
        /// Its colour.
        color: [f32; 3],
    },
    /// A material names a texture that does not exist.
    #[error("material {0} names a texture that does not exist")]
    MaterialTexture(usize),
    /// A material parameter out of its range.
    #[error("material {material} {error}")]
    Material {
        /// The material.
        material: usize,
        /// Which parameter.
        error: ParameterError,
    },
    /// A texture whose size and texels disagree, or with negative or non-finite texels.
    #[error("texture {texture} ({name}) is malformed")]
    Texture {
        /// The texture.
        texture: usize,
        /// Its name.
        name: String,
    },
    /// The mesh itself.
    #[error(transparent)]
    Mesh(#[from] MeshError),
}

impl Scene {
    /// Adds `mesh` (world space, geometric normals) with one material, instance id and
    /// emission.
    pub fn add(
        &mut self,
        mesh: &TriangleMesh,
        material: Material,
        instance: u32,
        emission: [f32; 3],
    ) {
        self.push(
            mesh,
            &[],
            &[],
            &Matrix4::identity(),
            material,
            instance,
            emission,
        );
    }

    /// Adds `mesh` transformed by the affine `world_from_object` (positions by the
    /// matrix, normals by its inverse transpose).
    pub fn add_instance(
        &mut self,
        mesh: &ShadedMesh,
        world_from_object: &Matrix4<f64>,
        material: Material,
        instance: u32,
    ) {
        self.push(
            &mesh.mesh,
            &mesh.normals,
            &mesh.uvs,
            world_from_object,
            material,
            instance,
            [0.0; 3],
        );
    }

    /// Adds a texture and returns its index.
    pub fn add_texture(&mut self, texture: Texture) -> u32 {
        self.textures.push(texture);
        (self.textures.len() - 1) as u32
    }

    /// Adds a spherical area light (a UV sphere of 24 x 48 quads, emitting outwards).
    pub fn add_sphere_light(
        &mut self,
        centre: [f64; 3],
        radius_m: f64,
        radiance: [f32; 3],
        instance: u32,
    ) {
        let m = Matrix4::new_translation(&Vector3::from(centre)) * Matrix4::new_scaling(radius_m);
        self.push(
            &crate::primitives::uv_sphere(24, 48),
            &[],
            &[],
            &m,
            Material::diffuse([0.0; 3]),
            instance,
            radiance,
        );
    }

    #[allow(clippy::too_many_arguments)]
    fn push(
        &mut self,
        mesh: &TriangleMesh,
        normals: &[[f32; 3]],
        uvs: &[[f32; 2]],
        world_from_object: &Matrix4<f64>,
        material: Material,
        instance: u32,
        emission: [f32; 3],
    ) {
        let m = self.materials.len() as u32;
        self.materials.push(material);
        let linear = world_from_object.fixed_view::<3, 3>(0, 0).into_owned();
        let normal_matrix = linear.try_inverse().map(|i| i.transpose());
        let flip = linear.determinant() < 0.0;
        let base = self.mesh.positions.len() as u32;
        for (i, p) in mesh.positions.iter().enumerate() {
            let q = world_from_object
                * nalgebra::Vector4::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]), 1.0);
            self.mesh
                .positions
                .push([q.x as f32, q.y as f32, q.z as f32]);
            let n = normals
                .get(i)
                .zip(normal_matrix.as_ref())
                .map(|(n, nm)| nm * Vector3::new(f64::from(n[0]), f64::from(n[1]), f64::from(n[2])))
                .filter(|n| n.iter().all(|c| c.is_finite()) && n.norm() > 1e-12)
                .map_or([0.0; 3], |n| {
                    let n = n.normalize();
                    [n.x as f32, n.y as f32, n.z as f32]
                });
            self.normals.push(n);
            let uv = uvs
                .get(i)
                .copied()
                .filter(|uv| uv.iter().all(|c| c.is_finite()))
                .unwrap_or([0.0; 2]);
            self.uvs.push(uv);
        }
        let n_vertices = mesh.positions.len() as u32;
        let finite_vertex: Vec<bool> = self.mesh.positions[base as usize..]
            .iter()
            .map(|p| p.iter().all(|c| c.is_finite()))
            .collect();
        // Unusable vertices stay (indices must not shift) but at a harmless position.
        for (p, ok) in self.mesh.positions[base as usize..]
            .iter_mut()
            .zip(&finite_vertex)
        {
            if !ok {
                *p = [0.0; 3];
            }
        }
        for t in &mesh.triangles {
            let finite = t
                .iter()
                .all(|&k| k < n_vertices && finite_vertex[k as usize]);
            if !finite {
                self.skipped_triangles += 1;
                continue;
            }
            let t = if flip { [t[0], t[2], t[1]] } else { *t };
            self.mesh.triangles.push(t.map(|k| k + base));
            self.material_of.push(m);
            self.instance_of.push(instance);
            self.emission_of.push(emission);
        }
    }

    /// Whether any material has an alpha cut-out map.
    pub fn has_cutouts(&self) -> bool {
        self.materials.iter().any(|m| m.alpha_map.is_some())
    }

    /// Checks the per-triangle tables and values; NaN or negative values are errors.
    pub fn validate(&self) -> Result<(), SceneError> {
        let n = self.mesh.triangles.len();
        if self.material_of.len() != n || self.instance_of.len() != n || self.emission_of.len() != n
        {
            return Err(SceneError::TriangleTables);
        }
        let nv = self.mesh.positions.len();
        if self.normals.len() != nv || self.uvs.len() != nv {
            return Err(SceneError::VertexTables);
        }
        if let Some(i) = self
            .material_of
            .iter()
            .position(|&m| m as usize >= self.materials.len())
        {
            return Err(SceneError::MaterialIndex {
                triangle: i,
                material: self.material_of[i],
                materials: self.materials.len(),
            });
        }
        let bad = |c: &[f32; 3]| c.iter().any(|x| !x.is_finite() || *x < 0.0);
        if let Some(i) = self.emission_of.iter().position(bad) {
            return Err(SceneError::Emission {
                triangle: i,
                emission: self.emission_of[i],
            });
        }
        if bad(&self.environment) {
            return Err(SceneError::Environment(self.environment));
        }
        let texture_ok = |t: Option<u32>| t.is_none_or(|t| (t as usize) < self.textures.len());
        if let Some(env) = &self.environment_map
            && !texture_ok(Some(env.texture))
        {
            return Err(SceneError::EnvironmentTexture(env.texture));
        }
        for (i, m) in self.materials.iter().enumerate() {
            let a = m.color;
            if bad(&a) || a.iter().any(|x| *x > 1.0) {
                return Err(SceneError::Color {
                    material: i,
                    color: a,
                });
            }
            if !texture_ok(m.color_map) || !texture_ok(m.alpha_map) {
                return Err(SceneError::MaterialTexture(i));
            }
            m.bsdf
                .model()
                .check()
                .map_err(|error| SceneError::Material { material: i, error })?;
        }
        for (i, t) in self.textures.iter().enumerate() {
            if t.width == 0
                || t.height == 0
                || t.len() != (t.width * t.height) as usize
                || t.texels().flatten().any(|c| !c.is_finite() || c < 0.0)
            {
                return Err(SceneError::Texture {
                    texture: i,
                    name: t.name.clone(),
                });
            }
        }
        Ok(self.mesh.validate()?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quad() -> ShadedMesh {
        ShadedMesh {
            mesh: TriangleMesh {
                positions: vec![
                    [0.0, 0.0, 0.0],
                    [1.0, 0.0, 0.0],
                    [1.0, 1.0, 0.0],
                    [f32::NAN, 0.0, 0.0],
                ],
                triangles: vec![[0, 1, 2], [0, 2, 3], [0, 1, 9]],
            },
            normals: vec![
                [0.0, 0.0, 2.0],
                [0.0, 0.0, 0.0],
                [f32::NAN, 0.0, 1.0],
                [0.0, 0.0, 1.0],
            ],
            uvs: vec![[0.0, 0.0], [1.0, 0.0], [1.0, f32::INFINITY], [0.0, 1.0]],
        }
    }

    #[test]
    fn instances_transform_vertices_and_normals_and_bad_data_is_contained() {
        let mut s = Scene::default();
        // Scale x by 2, mirror z, move by (0, 0, 1).
        let m = Matrix4::new_translation(&Vector3::new(0.0, 0.0, 1.0))
            * Matrix4::from_diagonal(&nalgebra::Vector4::new(2.0, 1.0, -1.0, 1.0));
        s.add_instance(&quad(), &m, Material::diffuse([0.5; 3]), 7);
        // The NaN-vertex triangle and the out-of-range one are skipped.
        assert_eq!(s.mesh.triangles.len(), 1);
        assert_eq!(s.skipped_triangles, 2);
        assert_eq!(s.mesh.positions[1], [2.0, 0.0, 1.0]);
        // The mirror flips the winding so the geometric normal follows the normals.
        assert_eq!(s.mesh.triangles[0], [0, 2, 1]);
        assert_eq!(s.normals[0], [0.0, 0.0, -1.0]);
        assert_eq!(s.normals[1], [0.0; 3], "zero normals fall back");
        assert_eq!(s.normals[2], [0.0; 3], "NaN normals fall back");
        assert_eq!(s.uvs[2], [0.0; 2], "non-finite UVs become 0");
        assert_eq!(s.instance_of, vec![7]);
        s.validate().unwrap();
    }

    #[test]
    fn sphere_lights_emit_outwards_and_validation_names_the_problem() {
        let mut s = Scene::default();
        s.add_sphere_light([1.0, 2.0, 3.0], 0.5, [4.0; 3], 1);
        let [a, b, c] = s.mesh.corners(100);
        let centroid = Vector3::new(
            f64::from(a[0] + b[0] + c[0]) / 3.0 - 1.0,
            f64::from(a[1] + b[1] + c[1]) / 3.0 - 2.0,
            f64::from(a[2] + b[2] + c[2]) / 3.0 - 3.0,
        );
        let v = |p: [f32; 3]| Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
        let n = (v(b) - v(a)).cross(&(v(c) - v(a)));
        assert!(n.dot(&centroid) > 0.0);
        assert!((centroid.norm() - 0.5).abs() < 0.01);
        s.validate().unwrap();
        s.materials[0] = Material::plastic([0.5; 3], 0.2).with_color_map(3);
        assert_eq!(s.validate().unwrap_err(), SceneError::MaterialTexture(0));
        s.materials[0] = Material::plastic([0.5; 3], 0.0);
        let e = s.validate().unwrap_err().to_string();
        assert!(
            e.starts_with("material 0 ") && e.contains("roughness"),
            "{e}"
        );
    }
}

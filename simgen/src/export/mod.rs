//! Exporters: simgen scenes to Mitsuba (the renderer cross-check) and generated
//! datasets to the layouts other registration code reads ([`layouts`], one module per
//! layout).

pub mod layouts;
pub mod mitsuba;
mod scannet;
mod threedmatch;
mod threedmatch_rgbd;

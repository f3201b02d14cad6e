//! Exporters of generated datasets to the layouts other registration code reads
//! ([`layouts`], one module per layout). Scenes go to Mitsuba through
//! `render::mitsuba`.

pub mod layouts;
mod scannet;
mod threedmatch;
mod threedmatch_rgbd;

//! Exporters: simgen scenes to Mitsuba (the renderer cross-check) and generated
//! datasets to the layouts other registration code reads.

pub mod layouts;
pub mod mitsuba;

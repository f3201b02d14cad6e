//! `bench`: how every method of the toolkit is measured, and how datasets are inspected.
//!
//! Role (ARCHITECTURE.md §7). Three stages, each writing files so a run can be
//! inspected, resumed and merged:
//!
//! - [`runner`] (`run`): pairs x methods → per-pair estimates (`runs/<method>.jsonl`);
//! - [`eval`] (`eval`): estimates → per-pair errors (`errors.csv`) and summaries per
//!   split bin (`summary.json`);
//! - [`report`] (`report`): summaries → Markdown, LaTeX and CSV tables, PNG/SVG plots
//!   and `SETUP.md`.
//!
//! Pairs come from a [`protocol`] ([`pairs`] caches them with overlap and 3D-PSNR);
//! [`metrics`] holds the one implementation of every metric; [`splits`] the bins.
//! Methods are reached only through `rgbd::RegistrationMethod` ([`methods`],
//! [`external`]), each behind the per-pair [`watchdog`], so no tensor type appears here.
//! [`job`] composes the stages of one benchmark job from its typed configuration.
//! [`inspect`] is `bench datasets`.
//!
//! Conventions are `rgbd`'s: estimates are `est_ref_from_src`; units are in names
//! (`rre_deg`, `rte_cm`).

#![deny(missing_docs)]

pub mod eval;
pub mod external;
pub mod inspect;
pub mod job;
pub mod methods;
pub mod metrics;
pub mod pairs;
pub mod plots;
pub mod protocol;
pub mod report;
pub mod runner;
pub mod splits;
pub mod tables;
pub mod watchdog;

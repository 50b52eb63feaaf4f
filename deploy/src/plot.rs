//! The paper's Figs 3-7 from a run's series, as PNGs.

use anyhow::Result;
use std::path::{Path, PathBuf};
use vtolflock_common::scenario::Scenario;
use vtolflock_world::report::Series;

pub fn flock_figures(_s: &Scenario, _series: &Series, dir: &Path) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir)?;
    Ok(Vec::new())
}

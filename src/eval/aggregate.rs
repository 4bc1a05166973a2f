//! Aggregation of per-sample correctness into fractions per category and over all samples (cpas
//! `correct_counters / total_counters`).
//!
//! The "all" fraction is instance-weighted: correct samples over all samples, not a mean of the category
//! fractions.

use std::collections::BTreeMap;

use super::EvalError;
use super::pose::{PoseErrors, ThresholdGrid};

/// Sample and correct counts of one category (or of all samples) over the cells of a grid.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct CellCounts {
    /// Samples added.
    pub total: u64,
    /// Correct samples per grid cell, in [`ThresholdGrid::cells`] order.
    pub correct: Vec<u64>,
}

impl CellCounts {
    fn new(cells: usize) -> Self {
        Self {
            total: 0,
            correct: vec![0; cells],
        }
    }

    fn add(&mut self, correct: &[bool]) {
        self.total += 1;
        for (count, &ok) in self.correct.iter_mut().zip(correct) {
            *count += u64::from(ok);
        }
    }

    /// Correct fraction per cell, in `[0, 1]`; NaN for every cell when no sample was added (as cpas' 0/0).
    pub fn fractions(&self) -> Vec<f64> {
        self.correct
            .iter()
            .map(|&c| c as f64 / self.total as f64)
            .collect()
    }
}

/// Correctness counts of one [`ThresholdGrid`], per category and over all samples.
#[derive(Debug, Clone, PartialEq)]
pub struct CorrectnessCounts {
    grid: ThresholdGrid,
    per_category: BTreeMap<String, CellCounts>,
    all: CellCounts,
}

impl CorrectnessCounts {
    /// Empty counts for `grid`.
    pub fn new(grid: ThresholdGrid) -> Self {
        let all = CellCounts::new(grid.len());
        Self {
            grid,
            per_category: BTreeMap::new(),
            all,
        }
    }

    /// The grid counted.
    pub fn grid(&self) -> &ThresholdGrid {
        &self.grid
    }

    /// Adds one sample of `category`. Errors (and counts nothing) if the grid checks an F-score and
    /// `errors.fscore` is `None`.
    pub fn add(&mut self, category: &str, errors: &PoseErrors) -> Result<(), EvalError> {
        let correct = self.grid.evaluate(errors)?;
        let cells = self.grid.len();
        self.per_category
            .entry(category.to_owned())
            .or_insert_with(|| CellCounts::new(cells))
            .add(&correct);
        self.all.add(&correct);
        Ok(())
    }

    /// Categories with at least one sample, sorted by name.
    pub fn categories(&self) -> impl Iterator<Item = &str> {
        self.per_category.keys().map(String::as_str)
    }

    /// Counts of one category; `None` if it has no sample.
    pub fn category(&self, category: &str) -> Option<&CellCounts> {
        self.per_category.get(category)
    }

    /// Counts over all samples.
    pub fn all(&self) -> &CellCounts {
        &self.all
    }
}

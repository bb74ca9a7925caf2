//! Patches that keep a mirror of a [`WorldMemory`] up to date, for a planner on another thread
//! that must never read the memory the pipeline writes.
//!
//! A mirror that is at the memory's grid position (its generation) receives the changed cells;
//! one that is not receives the whole memory. A whole patch travels in a buffer the mirror hands
//! back when it applies it ([`WorldMemory::apply_patch`] returns the copy it replaced), so that a
//! grid that keeps moving allocates nothing once both sides hold a copy: megabytes allocated on
//! one thread and freed on another grow a process's memory in steps.

use super::{CellRect, MemoryConfig, MemoryError, WorldMemory};

/// What [`WorldMemory::take_patch`] gives: what a mirror of the memory needs to catch up.
#[derive(Debug, Clone)]
pub enum MemoryPatch {
    /// The grid moved since the mirror's copy (or the mirror is new): all of it.
    Whole(Box<WorldMemory>),
    /// The cells that changed, the grid where it was.
    Cells(MemoryCells),
}

/// A rectangle of a memory's cells, row by row, with the memory's settings and grid position.
#[derive(Debug, Clone)]
pub struct MemoryCells {
    pub(super) cfg: MemoryConfig,
    pub(super) generation: u64,
    pub(super) rect: CellRect,
    pub(super) mu: Vec<f32>,
    pub(super) nu: Vec<f32>,
    pub(super) confidence: Vec<f32>,
}

impl WorldMemory {
    /// Takes the changes since the last call as a patch that brings a mirror of this memory up
    /// to date: the changed cells when the mirror's grid is where this one's is (its
    /// generation is `mirror_generation`), else the whole memory. `None` when nothing changed.
    ///
    /// A whole patch is written into `spare` when it holds a copy (one that
    /// [`WorldMemory::apply_patch`] gave back), reusing its buffers; `spare` is left alone
    /// otherwise.
    pub fn take_patch(
        &mut self,
        mirror_generation: u64,
        spare: &mut Option<Box<WorldMemory>>,
    ) -> Option<MemoryPatch> {
        if mirror_generation != self.generation {
            let whole = match spare.take() {
                Some(mut copy) => {
                    copy.copy_from(self);
                    copy
                }
                None => Box::new(self.clone()),
            };
            self.changed = None;
            return Some(MemoryPatch::Whole(whole));
        }
        let rect = self.changed.take()?;
        let (w, h) = (rect.x1 - rect.x0, rect.y1 - rect.y0);
        let mut cells = MemoryCells {
            cfg: self.cfg,
            generation: self.generation,
            rect,
            mu: Vec::with_capacity(w * h),
            nu: Vec::with_capacity(w * h),
            confidence: Vec::with_capacity(w * h),
        };
        let nx = self.nx();
        for iy in rect.y0..rect.y1 {
            let row = iy * nx + rect.x0..iy * nx + rect.x1;
            cells.mu.extend_from_slice(&self.mu[row.clone()]);
            cells.nu.extend_from_slice(&self.nu[row.clone()]);
            cells.confidence.extend_from_slice(&self.confidence[row]);
        }
        Some(MemoryPatch::Cells(cells))
    }

    /// Applies a patch from [`WorldMemory::take_patch`] of the memory this one mirrors; its
    /// cells join this memory's changes. A whole patch replaces this memory, and the copy it
    /// replaced is returned, for the next [`WorldMemory::take_patch`] to reuse. A patch of cells
    /// made for another grid position is refused, with this memory unchanged.
    pub fn apply_patch(
        &mut self,
        patch: MemoryPatch,
    ) -> Result<Option<Box<WorldMemory>>, MemoryError> {
        let cells = match patch {
            MemoryPatch::Whole(mut whole) => {
                let changed = match (self.changed, whole.changed) {
                    (Some(a), Some(b)) => Some(a.union(b)),
                    (a, b) => a.or(b),
                };
                std::mem::swap(self, &mut *whole);
                self.changed = changed;
                return Ok(Some(whole));
            }
            MemoryPatch::Cells(cells) => cells,
        };
        let rect = cells.rect;
        let n = (rect.x1 - rect.x0) * (rect.y1 - rect.y0);
        if cells.generation != self.generation
            || rect.x1 > self.nx()
            || rect.y1 > self.ny()
            || rect.x0 > rect.x1
            || rect.y0 > rect.y1
            || [cells.mu.len(), cells.nu.len(), cells.confidence.len()] != [n; 3]
        {
            return Err(MemoryError::PatchMismatch {
                patch_generation: cells.generation,
                generation: self.generation,
            });
        }
        self.set_unseen(cells.cfg.unseen);
        let (nx, w) = (self.nx(), rect.x1 - rect.x0);
        for (k, iy) in (rect.y0..rect.y1).enumerate() {
            let row = iy * nx + rect.x0..iy * nx + rect.x1;
            let from = k * w..(k + 1) * w;
            self.mu[row.clone()].copy_from_slice(&cells.mu[from.clone()]);
            self.nu[row.clone()].copy_from_slice(&cells.nu[from.clone()]);
            self.confidence[row].copy_from_slice(&cells.confidence[from]);
        }
        self.changed = Some(self.changed.map_or(rect, |c| c.union(rect)));
        Ok(None)
    }

    /// Makes this memory a copy of `src`, in its own buffers where they are large enough (a
    /// fusion's scratch is not copied: it holds nothing between calls).
    fn copy_from(&mut self, src: &WorldMemory) {
        self.cfg = src.cfg;
        (self.x, self.y) = (src.x, src.y);
        self.mu.clone_from(&src.mu);
        self.nu.clone_from(&src.nu);
        self.confidence.clone_from(&src.confidence);
        self.changed = src.changed;
        self.generation = src.generation;
        self.scratch.clear();
    }
}

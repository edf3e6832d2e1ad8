//! What a run tells: progress events for bars, and the [`Report`] (`--report`) of counts, timings and what each
//! rule decided.

use std::path::PathBuf;

use serde::Serialize;

use super::OutlierMode;

/// Progress of a run, for bars.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// A stage starts; `total` units of work (points) if known.
    Stage {
        /// `scan`, `bin`, `clean`, `write`.
        name: &'static str,
        /// Units of work.
        total: Option<u64>,
    },
    /// `done` more units of the current stage.
    Advance(u64),
    /// A sentence worth showing (the radius chosen, the tiling).
    Note(String),
    /// A file of a catalogue is written.
    FileDone {
        /// Files done so far.
        done: usize,
        /// Files in the run.
        files: usize,
        /// Its report.
        report: Box<Report>,
    },
}

/// Counts and timings of a run (`--report`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct Report {
    /// The input.
    pub input: PathBuf,
    /// The output.
    pub output: PathBuf,
    /// Points read.
    pub points_in: u64,
    /// Points written.
    pub points_out: u64,
    /// Points already classified as noise that were passed through (with `skip_classified`).
    pub skipped_classified: u64,
    /// Points judged outliers.
    pub outliers: u64,
    /// Of those, the ones the outlier network flags, and the ones the isolation and the off-surface tests add.
    pub outliers_by: OutlierCounts,
    /// Outliers dropped (remove mode).
    pub removed: u64,
    /// Points written whose position changed.
    pub moved: u64,
    /// Outlier handling used.
    pub outlier_mode: Option<OutlierMode>,
    /// Patch radius in file units.
    pub radius: f64,
    /// How the radius was chosen.
    pub radius_reason: String,
    /// Patch radius of the outlier pass in file units (a fraction of `radius`), 0 without one.
    pub outlier_radius: f64,
    /// Halo width in file units.
    pub halo: f64,
    /// Tiles holding points.
    pub tiles: usize,
    /// Tile side in file units.
    pub tile_size: f64,
    /// Worker threads cleaning tiles.
    pub workers: usize,
    /// Denoising passes: the most a point can get (the halo allows for them).
    pub iterations: usize,
    /// Share of the scan's sample that reads noise-free (`Settings::noise_free_check`); `None` where the check
    /// did not run. At least `PassSchedule::noise_free`: the cloud was not denoised (`iterations` 0).
    pub noise_free_share: Option<f64>,
    /// Share of the scan's sample that the outlier network flags (`Settings::contamination_check`); `None` where
    /// the check did not run.
    pub contaminated_share: Option<f64>,
    /// The cloud's typical spacing, where that share made it contaminated and the spacing test ran
    /// (`Settings::typical_spacing`), in file units.
    pub typical_spacing: Option<f64>,
    /// Denoising passes per written point, on average (the pass schedule gives each point its own count).
    pub mean_passes: f64,
    /// Points loaded into tiles (core + halo) over core points.
    pub halo_overhead: f64,
    /// Patches through each network.
    pub outlier_patches: usize,
    /// Patches through the denoiser.
    pub denoise_patches: usize,
    /// Their real (non-padding) rows, of `denoise_patches` × the network's points per patch.
    #[serde(default)]
    pub denoise_rows: usize,
    /// Seconds per stage (wall clock), and inside the clean stage the summed worker seconds per step.
    pub seconds: StageSeconds,
    /// Points in per second, end to end.
    pub points_per_second: f64,
    /// Peak resident memory of the process (VmHWM), bytes, where the OS tells.
    pub peak_rss_bytes: Option<u64>,
    /// How the run treated an airborne tile; `None` for an object scan.
    pub airborne: Option<AirborneReport>,
    /// Why the cloud was written unchanged, where there was nothing to clean (one point, every point in one
    /// place, too few points to read a density from); `None` where it was cleaned.
    pub passed_through: Option<String>,
    /// Scratch directories and temporary outputs of interrupted runs (their process gone) that this run removed.
    pub stale_removed: Vec<PathBuf>,
}

impl Report {
    /// Adds the tiles' work of a file's parts (their reports, see [`super::clean_part`]) to this report of the
    /// file written from them: tiles, patches, who flagged the outliers, what the airborne rules left, the
    /// clean stage's seconds; the halo overhead and passes weighted by each part's points. The total seconds
    /// become the parts' and the writing's together (the file's jobs one after another), and the rate with them.
    pub fn add_parts_work<'a>(&mut self, parts: impl IntoIterator<Item = &'a Report>) {
        let (mut loaded, mut passes, mut cleaned) = (0.0, 0.0, 0u64);
        for p in parts {
            self.tiles += p.tiles;
            self.workers = self.workers.max(p.workers);
            self.tile_size = self.tile_size.max(p.tile_size);
            self.outlier_patches += p.outlier_patches;
            self.denoise_patches += p.denoise_patches;
            self.denoise_rows += p.denoise_rows;
            let (o, q) = (&mut self.outliers_by, &p.outliers_by);
            o.network += q.network;
            o.isolation += q.isolation;
            o.off_surface += q.off_surface;
            o.spacing += q.spacing;
            if let (Some(a), Some(b)) = (&mut self.airborne, &p.airborne) {
                a.low_noise += b.low_noise;
                a.high_noise += b.high_noise;
                a.left_by_class += b.left_by_class;
                a.left_by_returns += b.left_by_returns;
                a.left_by_geometry += b.left_by_geometry;
                a.left_by_fit += b.left_by_fit;
            }
            let (s, t) = (&mut self.seconds, &p.seconds);
            s.total += t.total;
            s.bin += t.bin;
            s.clean += t.clean;
            s.load += t.load;
            s.patches += t.patches;
            s.outlier_network += t.outlier_network;
            s.denoise_network += t.denoise_network;
            s.neighbours += t.neighbours;
            loaded += p.halo_overhead * p.points_in as f64;
            passes += p.mean_passes * p.points_in as f64;
            cleaned += p.points_in;
        }
        if cleaned > 0 {
            self.halo_overhead = loaded / cleaned as f64;
            self.mean_passes = passes / cleaned as f64;
        }
        self.points_per_second = self.points_in as f64 / self.seconds.total.max(1e-9);
    }
}

/// What the airborne rules did in a run ([`Report::airborne`]).
#[derive(Debug, Clone, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct AirborneReport {
    /// The file is classified: classes decided what was denoised (else returns and geometry did).
    pub classified: bool,
    /// Classes denoised where classified.
    pub surface_classes: Vec<u8>,
    /// Metres per file unit, and where that came from (`crs`, `option` or `assumed`).
    pub metres_per_unit: f64,
    /// `crs`, `option` or `assumed` (no CRS unit: metres).
    pub unit_source: String,
    /// Points the noise tests found below the survey of their column (low noise).
    pub low_noise: u64,
    /// Points they found above it (high noise).
    pub high_noise: u64,
    /// Points not denoised because of their class.
    pub left_by_class: u64,
    /// Points not denoised because they are a return of a pulse that went on (multi-return, not the last).
    pub left_by_returns: u64,
    /// Points not denoised because their neighbourhood is volumetric at every scale.
    pub left_by_geometry: u64,
    /// Surface points the height-field fit left where they were (their group reads noise-free, or the fit does
    /// not describe the surface there).
    pub left_by_fit: u64,
    /// The ground's noise (metres: the median residual of its reference fits) where it passes the gate and the
    /// ground is denoised; `None`: it reads noise-free and is left.
    pub ground_noise: Option<f64>,
    /// The same for the other surface classes.
    pub other_surface_noise: Option<f64>,
    /// Points of the full-density windows the noise was read on.
    pub window_points: u64,
}

/// Who flagged a run's outliers ([`Report::outliers_by`]); they sum to [`Report::outliers`].
#[derive(Debug, Clone, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct OutlierCounts {
    /// Flagged by the outlier network.
    pub network: u64,
    /// Added by the isolation test.
    pub isolation: u64,
    /// Added by the off-surface test (not also isolated).
    pub off_surface: u64,
    /// Added by the spacing test (neither isolated nor off the surface).
    pub spacing: u64,
    /// Flagged by the network but kept: in the noise band of the surface (not counted in the outliers).
    #[serde(default)]
    pub noise_band: u64,
}

/// Wall-clock seconds per stage, and summed worker seconds per step of the clean stage.
#[derive(Debug, Clone, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct StageSeconds {
    /// Bounds and sample.
    pub scan: f64,
    /// The noise-free check on the sample (`Settings::noise_free_check`; 0 where it did not run).
    pub noise_check: f64,
    /// The contamination check on the sample (`Settings::contamination_check`; 0 where it did not run).
    pub contamination_check: f64,
    /// Binning into tiles.
    pub bin: f64,
    /// Cleaning the tiles (wall clock).
    pub clean: f64,
    /// Merging and writing.
    pub write: f64,
    /// The whole run.
    pub total: f64,
    /// Worker seconds loading tiles.
    pub load: f64,
    /// Worker seconds cutting patches.
    pub patches: f64,
    /// Worker seconds in the outlier network.
    pub outlier_network: f64,
    /// Worker seconds in the denoiser.
    pub denoise_network: f64,
    /// Worker seconds building indices and inflation neighbourhoods and inflating.
    pub neighbours: f64,
}

/// Peak resident set size of this process, from `/proc/self/status`.
pub fn peak_rss() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

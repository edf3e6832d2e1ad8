//! Proof that cleaning helps: corruption generators, the paper's metrics (Chamfer, RMSD, outlier
//! precision/recall/F1/F2), the classic baselines (SOR, radius outlier removal, jet smoothing, bilateral), and
//! the quality and throughput benches.
//!
//! Its contents arrive with the eval issue (#6); until then it holds no code.

//! The cleaning pipeline: read → tile → outlier network → denoise passes with inflation → merge, as worker stages
//! joined by bounded channels. The only crate that spawns threads.
//!
//! Its contents arrive with the pipeline issue (#5); until then it holds no code.

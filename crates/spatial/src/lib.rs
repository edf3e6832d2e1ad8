//! Where points are: neighbour search (k-NN and radius), the fixed-size local patches the networks consume, and
//! the tiling with halos that lets a file larger than memory stream through bounded-memory stages.
//!
//! This crate knows coordinates and original point indices from `pointclean-io`; it knows nothing about networks
//! or files' attributes. Its contents arrive with the spatial issue (#3); until then it holds no code.

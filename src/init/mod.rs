//! Initialization of an object from one view: per-view estimates of pose, scale, shape and a probability
//! over the SO(3) grid; the view whose grid probability peaks highest seeds the track (method §5.2 "best").

pub mod fast_net;
pub mod grid_search;
pub mod model;
pub mod network;
pub mod network_init;

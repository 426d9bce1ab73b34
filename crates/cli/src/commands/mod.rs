pub mod bench;
pub mod cluster;
pub mod device;
pub mod evaluation;
pub mod navigate;
pub mod scenes;
pub mod service;
pub mod train;

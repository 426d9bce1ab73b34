pub mod bench;
pub mod device;
pub mod scenes;
pub mod train;

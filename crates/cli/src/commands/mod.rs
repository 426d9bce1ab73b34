pub mod bench;
pub mod device;
pub mod navigate;
pub mod scenes;
pub mod train;

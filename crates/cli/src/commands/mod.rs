pub mod bench;
pub mod scenes;

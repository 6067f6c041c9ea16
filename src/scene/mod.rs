//! Scenes: the TOML scene-file format (`file`), its validated in-memory model
//! (`model`), and the embedded default scene.

pub mod error;
pub mod file;
pub mod model;
pub mod read;
mod rules;
mod spec;
mod syntax;
mod validate;

pub use error::SceneError;
pub use file::{load_scene_file, load_scene_file_with_text, parse_scene_str};

/// The file name the embedded default scene is parsed under.
pub const DEFAULT_SCENE_NAME: &str = "<embedded default scene>";
pub use model::*;

/// Text of the built-in demo scene: a target behind fog seen by a gated camera.
pub const DEFAULT_SCENE_TOML: &str = include_str!("../../scenes/default.toml");

/// The built-in demo scene used when `undique render` gets no scene argument.
pub fn default_scene() -> Scene {
    parse_scene_str(DEFAULT_SCENE_TOML, DEFAULT_SCENE_NAME)
        .expect("the embedded default scene is valid")
}

//! Scenes compiled into the binary, so the main job needs no files.

/// `(name, TOML source)` of every embedded scene; the first is the default.
pub const BUILTIN_SCENES: &[(&str, &str)] = &[
    ("scene-1", include_str!("../../scenes/scene-1.toml")),
    ("scene-2", include_str!("../../scenes/scene-2.toml")),
    ("city", include_str!("../../scenes/city.toml")),
    ("lab", include_str!("../../scenes/lab.toml")),
];

/// Names of the embedded scenes, default first.
pub fn builtin_names() -> Vec<&'static str> {
    BUILTIN_SCENES.iter().map(|(n, _)| *n).collect()
}

/// The TOML source of an embedded scene.
pub fn builtin_source(name: &str) -> Option<&'static str> {
    BUILTIN_SCENES
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, src)| *src)
}

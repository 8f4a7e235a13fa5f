//! Which mocap body is which robot or target.
//!
//! A map file (TOML) lists the tracked bodies:
//!
//! ```toml
//! [[body]]
//! id = 101          # optitrack_rigid_body_t.id / body_pose_t.id
//! robot = "Ut1"
//!
//! [[body]]
//! name = "ugv_a1"   # body_pose_t.name
//! id = 201
//! target = "a1"
//! ```
//!
//! Each entry has an `id`, a `name` or both, and exactly one of `robot` and `target`, naming a
//! robot or target of the scene. Without a map file, [`BodyMap::default_for`] numbers the
//! robots 1..=N in scene order, then the moving targets N+1.. in scene order, and names every
//! body after its robot or target.

use planner::scene::Scenario;
pub use planner::tracking::Role;
use planner::tracking::{default_roles, resolve_role};
use serde::Deserialize;

/// One tracked body.
#[derive(Debug, Clone, PartialEq)]
pub struct Body {
    /// Rigid-body id, if matched by id.
    pub id: Option<i32>,
    /// Body name, if matched by name.
    pub name: Option<String>,
    /// The robot or target it is.
    pub role: Role,
    /// Display name: the robot's or target's scene name.
    pub label: String,
}

/// The body map: mocap bodies to robots and targets.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct BodyMap {
    /// The bodies, in file order.
    pub bodies: Vec<Body>,
}

/// A bad map file, naming the file, the entry and what is wrong.
#[derive(Debug, thiserror::Error)]
pub enum MapError {
    /// The file could not be read.
    #[error("map file {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// The file is not valid TOML of the expected shape.
    #[error("map file {origin}: {message}")]
    Syntax {
        /// The file.
        origin: String,
        /// The TOML error.
        message: String,
    },
    /// An entry is inconsistent with the scene or with other entries.
    #[error("map file {origin}, body #{index}: {message}")]
    Entry {
        /// The file.
        origin: String,
        /// 1-based entry number.
        index: usize,
        /// What is wrong.
        message: String,
    },
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawMap {
    #[serde(default)]
    body: Vec<RawBody>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawBody {
    id: Option<i32>,
    name: Option<String>,
    robot: Option<String>,
    target: Option<String>,
}

impl BodyMap {
    /// The default map: robots are bodies 1..=N (scene order), moving targets N+1.. (scene
    /// order); each body is also named after its robot or target. Static targets are not
    /// tracked.
    pub fn default_for(scenario: &Scenario) -> BodyMap {
        let bodies = default_roles(scenario)
            .into_iter()
            .enumerate()
            .map(|(i, (role, label))| Body {
                id: Some(i as i32 + 1),
                name: Some(label.clone()),
                role,
                label,
            })
            .collect();
        BodyMap { bodies }
    }

    /// Reads a map file against `scenario`.
    pub fn load(path: &std::path::Path, scenario: &Scenario) -> Result<BodyMap, MapError> {
        let text = std::fs::read_to_string(path).map_err(|source| MapError::Io {
            path: path.display().to_string(),
            source,
        })?;
        BodyMap::from_toml_str(&text, &path.display().to_string(), scenario)
    }

    /// Parses map text; `origin` names it in errors.
    pub fn from_toml_str(
        text: &str,
        origin: &str,
        scenario: &Scenario,
    ) -> Result<BodyMap, MapError> {
        let raw: RawMap = toml::from_str(text).map_err(|e| MapError::Syntax {
            origin: origin.to_string(),
            message: e.to_string().trim().replace('\n', " "),
        })?;
        let mut bodies: Vec<Body> = Vec::new();
        for (i, b) in raw.body.into_iter().enumerate() {
            let err = |message: String| MapError::Entry {
                origin: origin.to_string(),
                index: i + 1,
                message,
            };
            if b.id.is_none() && b.name.is_none() {
                return Err(err("needs an `id`, a `name` or both".into()));
            }
            let (role, label) =
                resolve_role(scenario, b.robot.as_deref(), b.target.as_deref()).map_err(err)?;
            if let Some(prev) = bodies.iter().find(|p| p.role == role) {
                return Err(err(format!(
                    "`{label}` is already body {}",
                    prev.describe()
                )));
            }
            if let Some(id) = b.id
                && bodies.iter().any(|p| p.id == Some(id))
            {
                return Err(err(format!("id {id} is used twice")));
            }
            if let Some(name) = &b.name
                && bodies.iter().any(|p| p.name.as_ref() == Some(name))
            {
                return Err(err(format!("name `{name}` is used twice")));
            }
            bodies.push(Body {
                id: b.id,
                name: b.name,
                role,
                label,
            });
        }
        Ok(BodyMap { bodies })
    }

    /// The body with rigid-body id `id`.
    pub fn by_id(&self, id: i32) -> Option<usize> {
        self.bodies.iter().position(|b| b.id == Some(id))
    }

    /// The body named `name`, else the one with id `id`.
    pub fn by_name_or_id(&self, name: &str, id: i32) -> Option<usize> {
        (!name.is_empty())
            .then(|| {
                self.bodies
                    .iter()
                    .position(|b| b.name.as_deref() == Some(name))
            })
            .flatten()
            .or_else(|| (id >= 0).then(|| self.by_id(id)).flatten())
    }

    /// The body standing for `role`.
    pub fn of(&self, role: Role) -> Option<usize> {
        self.bodies.iter().position(|b| b.role == role)
    }
}

impl Body {
    /// `id 3` / `"name"` / `id 3 ("name")`, for messages.
    pub fn describe(&self) -> String {
        match (&self.id, &self.name) {
            (Some(i), Some(n)) => format!("id {i} (\"{n}\")"),
            (Some(i), None) => format!("id {i}"),
            (None, Some(n)) => format!("\"{n}\""),
            (None, None) => "?".into(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lab() -> Scenario {
        Scenario::load("lab").unwrap()
    }

    #[test]
    fn default_map_numbers_robots_then_moving_targets() {
        let s = lab();
        let m = BodyMap::default_for(&s);
        assert_eq!(m.bodies.len(), 6);
        assert_eq!(m.by_id(1).map(|b| m.bodies[b].role), Some(Role::Robot(0)));
        assert_eq!(m.by_id(5).map(|b| m.bodies[b].role), Some(Role::Target(0)));
        assert_eq!(
            m.by_name_or_id("a2", -1).map(|b| m.bodies[b].role),
            Some(Role::Target(1))
        );
        assert_eq!(m.by_id(7), None);
    }

    #[test]
    fn map_file_resolves_names_and_rejects_mistakes() {
        let s = lab();
        let m = BodyMap::from_toml_str(
            "[[body]]\nid = 11\nrobot = \"Ui2\"\n[[body]]\nname = \"ugv\"\ntarget = \"a1\"\n",
            "m.toml",
            &s,
        )
        .unwrap();
        assert_eq!(m.by_id(11).map(|b| m.bodies[b].role), Some(Role::Robot(3)));
        assert_eq!(
            m.by_name_or_id("ugv", 11).map(|b| m.bodies[b].role),
            Some(Role::Target(0))
        );
        for (text, want) in [
            (
                "[[body]]\nid = 1\nrobot = \"X\"\n",
                "body #1: scene `lab` has no robot `X`",
            ),
            ("[[body]]\nrobot = \"Ut1\"\n", "body #1: needs an `id`"),
            (
                "[[body]]\nid = 1\nrobot = \"Ut1\"\ntarget = \"a1\"\n",
                "exactly one of",
            ),
            (
                "[[body]]\nid = 1\nrobot = \"Ut1\"\n[[body]]\nid = 1\nrobot = \"Ut2\"\n",
                "body #2: id 1 is used twice",
            ),
            (
                "[[body]]\nid = 1\nrobot = \"Ut1\"\n[[body]]\nid = 2\nrobot = \"Ut1\"\n",
                "body #2: `Ut1` is already body id 1",
            ),
            ("[[body]]\nid = \"x\"\n", "m.toml"),
            ("[[bodies]]\nid = 1\n", "unknown field"),
        ] {
            let e = BodyMap::from_toml_str(text, "m.toml", &s)
                .unwrap_err()
                .to_string();
            assert!(e.contains(want), "{text:?}: {e}");
        }
    }
}

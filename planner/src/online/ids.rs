//! Typed indices of the scene's robots and targets, for the loop's state types.

/// A robot of the scene (its index in `Scenario::robots`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct RobotId(pub usize);

/// A target of the scene (its index in `Scenario::targets`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct TargetId(pub usize);

impl RobotId {
    /// The scene index.
    pub fn index(self) -> usize {
        self.0
    }
}

impl TargetId {
    /// The scene index.
    pub fn index(self) -> usize {
        self.0
    }
}

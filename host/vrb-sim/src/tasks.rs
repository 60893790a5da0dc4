//! The kitchen tasks and their success checks (the Franka Kitchen goals:
//! a task is done when its joints are within an L2 distance of 0.3 of the goal).

use std::fmt;

/// L2 distance to the goal under which a task counts as done.
pub const SUCCESS_DISTANCE: f64 = 0.3;

/// One articulated-object task of the kitchen.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Task {
    /// Flip the light switch (hinge + slide, qpos 17-18).
    Light,
    /// Slide the cabinet door open (qpos 19).
    SlideCabinet,
    /// Open the right hinge-cabinet door (qpos 20-21).
    HingeCabinet,
    /// Open the microwave door (qpos 22).
    Microwave,
    /// Move the kettle onto the back burner (free joint, qpos 23-29).
    Kettle,
}

impl Task {
    /// Every task, in a fixed order.
    pub const ALL: [Task; 5] = [
        Task::Light,
        Task::SlideCabinet,
        Task::HingeCabinet,
        Task::Microwave,
        Task::Kettle,
    ];

    /// The name used on the command line and in files.
    pub fn name(self) -> &'static str {
        match self {
            Task::Light => "light",
            Task::SlideCabinet => "slide-cabinet",
            Task::HingeCabinet => "hinge-cabinet",
            Task::Microwave => "microwave",
            Task::Kettle => "kettle",
        }
    }

    /// First qpos index of the task's joints and their number.
    pub fn qpos_range(self) -> std::ops::Range<usize> {
        match self {
            Task::Light => 17..19,
            Task::SlideCabinet => 19..20,
            Task::HingeCabinet => 20..22,
            Task::Microwave => 22..23,
            Task::Kettle => 23..30,
        }
    }

    /// The goal of the task's joints.
    pub fn goal(self) -> &'static [f64] {
        match self {
            Task::Light => &[-0.69, -0.05],
            Task::SlideCabinet => &[0.37],
            Task::HingeCabinet => &[0.0, 1.45],
            Task::Microwave => &[-0.75],
            Task::Kettle => &[-0.23, 0.75, 1.62, 0.99, 0.0, 0.0, -0.06],
        }
    }

    /// The model site on the part a hand (or gripper) takes hold of.
    pub fn handle_site(self) -> &'static str {
        match self {
            Task::Light => "light_site",
            Task::SlideCabinet => "slide_site",
            Task::HingeCabinet => "hinge_site2",
            Task::Microwave => "microhandle_site",
            Task::Kettle => "kettle_site",
        }
    }

    /// The moving body a detector would box as the object.
    pub fn object_body(self) -> &'static str {
        match self {
            Task::Light => "lightswitchroot",
            Task::SlideCabinet => "slidelink",
            Task::HingeCabinet => "hingerightdoor",
            Task::Microwave => "microdoorroot",
            Task::Kettle => "kettleroot",
        }
    }

    /// The root body of the whole object a detector boxes: the microwave
    /// with its door, the kettle, the switch panel, the cabinet.
    pub fn detector_root(self) -> &'static str {
        match self {
            Task::Light => "lightswitchbaseroot",
            Task::SlideCabinet => "slidecabinet",
            Task::HingeCabinet => "hingecabinet",
            Task::Microwave => "microwave",
            Task::Kettle => "kettleroot",
        }
    }

    /// Whether the object is carried (a PORTABLE_OBJECT contact) rather than
    /// articulated in place (STATIONARY_OBJECT).
    pub fn portable(self) -> bool {
        self == Task::Kettle
    }

    /// The EPIC-KITCHENS verb and noun a person doing this would be narrated with.
    pub fn narration(self) -> (&'static str, &'static str) {
        match self {
            Task::Light => ("turn-on", "light"),
            Task::SlideCabinet => ("open", "cupboard"),
            Task::HingeCabinet => ("open", "cupboard"),
            Task::Microwave => ("open", "microwave"),
            Task::Kettle => ("take", "kettle"),
        }
    }

    /// L2 distance of the task's joints (a full qpos vector) to the goal.
    pub fn distance(self, qpos: &[f64]) -> f64 {
        let r = self.qpos_range();
        let Some(q) = qpos.get(r) else {
            return f64::INFINITY;
        };
        let d: f64 = q
            .iter()
            .zip(self.goal())
            .map(|(a, b)| (a - b) * (a - b))
            .sum();
        if d.is_finite() {
            d.sqrt()
        } else {
            f64::INFINITY
        }
    }

    /// Whether the task is done in this qpos.
    pub fn success(self, qpos: &[f64]) -> bool {
        self.distance(qpos) < SUCCESS_DISTANCE
    }
}

impl fmt::Display for Task {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl vrb_choice::Named for Task {
    const WHAT: &'static str = "task";
    const VALUES: &'static [Self] = &Task::ALL;
    fn name(self) -> &'static str {
        Task::name(self)
    }
    fn aliases(self) -> &'static [&'static str] {
        match self {
            Task::Light => &["light-switch"],
            Task::SlideCabinet => &["slide"],
            Task::HingeCabinet => &["hinge"],
            _ => &[],
        }
    }
}

vrb_choice::from_str_by_name!(Task);

#[cfg(test)]
mod tests {
    use super::*;

    /// The kitchen's initial qpos (its keyframe): no task done.
    const INIT: [f64; 30] = [
        0.16,
        -1.76,
        1.84,
        -2.51,
        0.36,
        0.79,
        1.55,
        0.0,
        0.0,
        1.25561e-05,
        1.57437e-07,
        1.25561e-05,
        1.57437e-07,
        1.25561e-05,
        1.57437e-07,
        1.25561e-05,
        1.57437e-07,
        8.24417e-05,
        9.48283e-05,
        0.0,
        0.0,
        0.0,
        0.0,
        -0.269,
        0.35,
        1.61523,
        1.0,
        1.34939e-19,
        -3.51612e-05,
        -7.50168e-19,
    ];

    #[test]
    fn nothing_is_done_at_the_start() {
        for t in Task::ALL {
            assert!(
                !t.success(&INIT),
                "{t} done at start, d = {}",
                t.distance(&INIT)
            );
        }
    }

    #[test]
    fn each_goal_state_is_a_success_of_that_task_only() {
        for t in Task::ALL {
            let mut q = INIT;
            q[t.qpos_range()].copy_from_slice(t.goal());
            assert!(t.success(&q), "{t}");
            for other in Task::ALL.iter().filter(|o| **o != t) {
                assert!(!other.success(&q), "{other} done by {t}'s goal");
            }
        }
    }

    #[test]
    fn the_threshold_is_an_l2_distance_of_0_3() {
        let mut q = INIT;
        q[22] = -0.75 + 0.29;
        assert!(Task::Microwave.success(&q));
        q[22] = -0.75 + 0.31;
        assert!(!Task::Microwave.success(&q));
        // Light: 0.2 and 0.2 off is 0.283 in L2.
        q[17] = -0.69 + 0.2;
        q[18] = -0.05 + 0.2;
        assert!(Task::Light.success(&q));
        q[17] = -0.69 + 0.25;
        assert!(!Task::Light.success(&q));
    }

    #[test]
    fn nan_or_short_state_never_succeeds() {
        let mut q = INIT;
        q[22] = f64::NAN;
        assert!(!Task::Microwave.success(&q));
        assert!(!Task::Kettle.success(&q[..20]));
    }

    #[test]
    fn names_round_trip() {
        for t in Task::ALL {
            assert_eq!(t.name().parse::<Task>().unwrap(), t);
        }
        assert!(
            "oven"
                .parse::<Task>()
                .unwrap_err()
                .to_string()
                .contains("microwave")
        );
    }
}

//! What the FCE goal planner does once its seek direction `d` is blocked.
//!
//! Directions are tried `turn_step_deg` (Δ) apart. Each function returns the move it chose (or
//! `None`: no free direction, the planner stays) and whether `d` itself was refused.
//!
//! - [`Escape::Slide`]: `d`, `g`, `f`, then `d` rotated ±30°, ±60°, ±90°: the first free one. No
//!   memory; between two walls it can circle for ever.
//! - [`Escape::WallFollow`] (default): on a refused `d` (and `g`), follow the obstacle's
//!   boundary, the wall on one hand: each step sweeps from 90° towards the wall away from it and
//!   takes the first free direction, so the planner hugs the boundary round convex and concave
//!   corners alike. It leaves once it is closer to the goal than where `d` was refused, by half
//!   a step, and the step towards the goal is free (Bug2's leave rule, Lumelsky & Stepanov 1987,
//!   with the hit distance as the memory). The hand is chosen by **rehearsal**: both ways round
//!   are followed on the map, with the same rules, for up to a budget of `2 × hit distance +
//!   laser range`, and the one that lets the planner go after the shorter way is taken (FCE's
//!   side when neither does). If the boundary has not let it go within that budget, the
//!   planner turns back and follows the other hand, each turn doubling the new ground allowed,
//!   so a wrong side costs a bounded detour instead of the obstacle's whole perimeter.
//! - [`Escape::VisitPenalty`]: every step picks, among the free directions, the one with the
//!   least `|angle from d| / π + weight · visits(cell it ends in)`, counting a visit each time a
//!   cell is entered: ground already covered costs like a turn, so loops fade out.
//! - [`Escape::Backtrack`]: a depth-first search with the goal as its guide. A step goes along
//!   the free direction nearest `d` that ends in a cell not entered before (cells smaller than
//!   a step over √2, so every step leaves its cell); with none, the planner steps back along its
//!   trail (a stack of its last `depth` positions) until a branch offers one.

use nalgebra::{Point2, Vector2};

use super::{FceGoal, FceGoalError, Mode, SegmentCheck, StepContext, rotated, side_of, unit_or};

/// The escape after a refused step; see the module docs.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub enum Escape {
    /// `d` rotated ±30°, ±60°, ±90°; no memory.
    Slide,
    /// Follow the boundary until closer to the goal than at the refused step.
    #[default]
    WallFollow,
    /// Penalise directions into cells already visited.
    VisitPenalty {
        /// Cost of one visit, in units of a half turn (π). Default 0.5.
        weight: f64,
        /// Side of a visit cell, in steps. Default 1.
        cell_steps: f64,
    },
    /// Depth-first search with a bounded trail.
    Backtrack {
        /// Positions kept on the trail. Default 4 000.
        depth: usize,
        /// Side of a visited cell, in steps. Default 0.7 (below 1/√2).
        cell_steps: f64,
    },
}

impl Escape {
    /// Every escape, with its default parameters, in table order.
    pub const ALL: [Self; 4] = [
        Self::WallFollow,
        Self::VisitPenalty {
            weight: 0.5,
            cell_steps: 1.0,
        },
        Self::Backtrack {
            depth: 4_000,
            cell_steps: 0.7,
        },
        Self::Slide,
    ];

    /// Command-line name: `wall-follow`, `visit-penalty`, `backtrack`, `slide`.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::Slide => "slide",
            Self::WallFollow => "wall-follow",
            Self::VisitPenalty { .. } => "visit-penalty",
            Self::Backtrack { .. } => "backtrack",
        }
    }

    /// The escape with this command-line name, with its default parameters.
    #[must_use]
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|e| e.name() == name)
    }

    /// Checks the escape's own parameters.
    ///
    /// # Errors
    /// [`FceGoalError::BadParameter`] naming the field.
    pub fn validate(self) -> Result<(), FceGoalError> {
        let bad = |field, rule, value| Err(FceGoalError::BadParameter { field, rule, value });
        match self {
            Self::Slide | Self::WallFollow => Ok(()),
            Self::VisitPenalty { weight, cell_steps } => {
                if !(weight >= 0.0 && weight.is_finite()) {
                    return bad("escape.weight", "inside [0, ∞)", weight);
                }
                check_cell(cell_steps)
            }
            Self::Backtrack { depth, cell_steps } => {
                if depth == 0 {
                    return bad("escape.depth", "at least 1", 0.0);
                }
                check_cell(cell_steps)
            }
        }
    }
}

fn check_cell(cell_steps: f64) -> Result<(), FceGoalError> {
    if cell_steps > 0.0 && cell_steps.is_finite() {
        Ok(())
    } else {
        Err(FceGoalError::BadParameter {
            field: "escape.cell_steps",
            rule: "inside (0, ∞)",
            value: cell_steps,
        })
    }
}

/// Which hand the wall is on while following it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Side {
    Left,
    Right,
}

impl Side {
    /// `+1` for a wall on the left (counter-clockwise of the heading), `-1` on the right.
    fn sign(self) -> f64 {
        match self {
            Self::Left => 1.0,
            Self::Right => -1.0,
        }
    }

    fn other(self) -> Self {
        match self {
            Self::Left => Self::Right,
            Self::Right => Self::Left,
        }
    }
}

/// The memory of a boundary being followed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Follow {
    side: Side,
    /// Distance to the goal where `d` was refused, m.
    hit_distance_m: f64,
    /// Path length since the hit or the last turn back, m.
    travelled_m: f64,
    /// Path length allowed on this side before turning back, m.
    budget_m: f64,
}

/// The first side is followed for this many times the hit distance (plus the laser's range)
/// before the planner turns back; each turn back doubles the new ground allowed.
const FIRST_BUDGET_FACTOR: f64 = 2.0;

/// A chosen step: where it ends and its unit direction.
type Step = (Point2<f64>, Vector2<f64>);
/// A step, or none when no direction is free.
type Move = Option<Step>;

/// The candidate `from + dir · len`, when it is free.
pub(super) fn free_step(
    from: Point2<f64>,
    dir: Vector2<f64>,
    len: f64,
    check: &impl SegmentCheck,
) -> Move {
    let to = from + dir * len;
    (to.x.is_finite() && to.y.is_finite() && check.segment_free(from, to)).then_some((to, dir))
}

/// Angles `k·Δ` for `k = 0 ..= max_deg / Δ`, on each side, smallest first; `first` (±1) says
/// which side comes first at equal angles; 180° once.
fn fan(step_deg: f64, max_deg: f64, first: f64) -> impl Iterator<Item = f64> {
    let n = (max_deg / step_deg).floor() as usize;
    (0..=n).flat_map(move |k| {
        let a = k as f64 * step_deg;
        let both = k > 0 && a < 180.0;
        [first * a, -first * a]
            .into_iter()
            .take(if both { 2 } else { 1 })
    })
}

impl FceGoal {
    pub(super) fn slide(&self, c: &StepContext, check: &impl SegmentCheck) -> (Move, bool) {
        if let Some(m) = self.try_dir(c.d, c.len, check) {
            return (Some(m), false);
        }
        let fan = [30.0, -30.0, 60.0, -60.0, 90.0, -90.0].map(|deg| rotated(c.d, deg));
        let chosen = [c.g, c.f]
            .into_iter()
            .chain(fan)
            .find_map(|dir| self.try_dir(dir, c.len, check));
        (chosen, true)
    }

    pub(super) fn wall_follow(
        &mut self,
        c: &StepContext,
        check: &impl SegmentCheck,
    ) -> (Move, bool) {
        let Mode::Follow(mut follow) = self.mode else {
            if let Some(m) = self.try_dir(c.d, c.len, check) {
                return (Some(m), false);
            }
            if let Some(m) = self.try_dir(c.g, c.len, check) {
                return (Some(m), true);
            }
            return (self.start_following(c, check), true);
        };
        if c.dist < follow.hit_distance_m - 0.5 * c.len
            && let Some(m) = self.try_dir(c.g, c.len, check)
        {
            self.mode = Mode::Seek;
            return (Some(m), false);
        }
        if follow.travelled_m > follow.budget_m {
            // Turn back: the wall on the other hand, and twice the new ground beyond the hit.
            follow.side = follow.side.other();
            follow.budget_m = follow.travelled_m + 2.0 * follow.budget_m;
            follow.travelled_m = 0.0;
            self.heading_rad += std::f64::consts::PI;
        }
        let heading = Vector2::new(self.heading_rad.cos(), self.heading_rad.sin());
        let m = self.boundary_step(self.position, heading, follow.side, c.len, check);
        if m.is_some() {
            follow.travelled_m += c.len;
        }
        self.mode = Mode::Follow(follow);
        (m, false)
    }

    /// The refused step that starts a boundary: choose the side and take the free direction
    /// nearest `d` on it. The side is the one whose boundary, followed on the map for up to the
    /// first side's budget, lets the planner go soonest ([`FceGoal::rehearse`]); if neither does,
    /// FCE's side.
    fn start_following(&mut self, c: &StepContext, check: &impl SegmentCheck) -> Move {
        let budget = FIRST_BUDGET_FACTOR * c.dist + self.max_range_m;
        let rehearsed = [1.0, -1.0].map(|s| self.rehearse(c, s, budget, check));
        let first = match rehearsed {
            [Some(l), Some(r)] => Some(if r < l { -1.0 } else { 1.0 }),
            [Some(_), None] => Some(1.0),
            [None, Some(_)] => Some(-1.0),
            [None, None] => None,
        };
        let fce_side = if side_of(c.d, c.f) < 0.0 { -1.0 } else { 1.0 };
        let first = first.unwrap_or(fce_side);
        let (m, side) = self
            .first_turn(self.position, c.d, first, c.len, check)
            .or_else(|| self.first_turn(self.position, c.d, -first, c.len, check))?;
        self.mode = Mode::Follow(Follow {
            side,
            hit_distance_m: c.dist,
            travelled_m: 0.0,
            budget_m: budget,
        });
        Some(m)
    }

    /// The first step round an obstacle, turning from `d` towards `turn` (+1 counter-clockwise)
    /// only, and the hand the wall is then on.
    fn first_turn(
        &self,
        from: Point2<f64>,
        d: Vector2<f64>,
        turn: f64,
        len: f64,
        check: &impl SegmentCheck,
    ) -> Option<(Step, Side)> {
        let step = self.params.turn_step_deg;
        let n = (180.0 / step).floor() as usize;
        // Turned left (counter-clockwise): the obstacle is on the right.
        let side = if turn > 0.0 { Side::Right } else { Side::Left };
        (1..=n).find_map(|k| {
            let dir = rotated(d, turn * k as f64 * step);
            free_step(from, dir, len, check).map(|m| (m, side))
        })
    }

    /// Follows the boundary on the map alone, turning `turn` first, as [`FceGoal::wall_follow`]
    /// would: the path length at which it would leave, or `None` if it would not within
    /// `horizon_m`.
    fn rehearse(
        &self,
        c: &StepContext,
        turn: f64,
        horizon_m: f64,
        check: &impl SegmentCheck,
    ) -> Option<f64> {
        let ((mut at, mut dir), side) = self.first_turn(self.position, c.d, turn, c.len, check)?;
        let mut travelled = c.len;
        while travelled <= horizon_m {
            let to_goal = self.goal - at;
            let dist = to_goal.norm();
            let len = self.params.step_m.min(dist);
            let g = unit_or(to_goal, Vector2::x());
            if dist < c.dist - 0.5 * len && free_step(at, g, len, check).is_some() {
                return Some(travelled);
            }
            (at, dir) = self.boundary_step(at, dir, side, len, check)?;
            travelled += len;
        }
        None
    }

    /// One step along a boundary with the wall on `side`: sweep from 90° towards the wall away
    /// from it, the first free direction.
    fn boundary_step(
        &self,
        from: Point2<f64>,
        heading: Vector2<f64>,
        side: Side,
        len: f64,
        check: &impl SegmentCheck,
    ) -> Move {
        let step = self.params.turn_step_deg;
        let n = (360.0 / step).floor() as usize;
        (0..n).find_map(|k| {
            let dir = rotated(heading, side.sign() * (90.0 - k as f64 * step));
            free_step(from, dir, len, check)
        })
    }

    pub(super) fn visit_penalty(
        &mut self,
        c: &StepContext,
        weight: f64,
        check: &impl SegmentCheck,
    ) -> (Move, bool) {
        if self.steps == 1 {
            self.visits.visit(self.position);
        }
        let first = if side_of(c.d, c.f) < 0.0 { -1.0 } else { 1.0 };
        let mut refused = false;
        let mut best: Option<(f64, Point2<f64>, Vector2<f64>)> = None;
        for a in fan(self.params.turn_step_deg, 180.0, first) {
            let turn = a.abs() / 180.0;
            if best.is_some_and(|b| b.0 <= turn) {
                break;
            }
            let Some((to, dir)) = self.try_dir(rotated(c.d, a), c.len, check) else {
                refused |= a == 0.0;
                continue;
            };
            let score = turn + weight * f64::from(self.visits.count(to));
            if best.is_none_or(|b| score < b.0) {
                best = Some((score, to, dir));
            }
        }
        let chosen = best.map(|(_, to, dir)| (to, dir));
        if let Some((to, _)) = chosen
            && self.visits.cell(to) != self.visits.cell(self.position)
        {
            self.visits.visit(to);
        }
        (chosen, refused)
    }

    pub(super) fn backtrack(
        &mut self,
        c: &StepContext,
        depth: usize,
        check: &impl SegmentCheck,
    ) -> (Move, bool) {
        if self.steps == 1 {
            self.visits.visit(self.position);
        }
        let here = self.visits.cell(self.position);
        let first = if side_of(c.d, c.f) < 0.0 { -1.0 } else { 1.0 };
        let mut refused = false;
        for a in fan(self.params.turn_step_deg, 180.0, first) {
            let Some((to, dir)) = self.try_dir(rotated(c.d, a), c.len, check) else {
                refused |= a == 0.0;
                continue;
            };
            if self.visits.cell(to) == here || self.visits.count(to) > 0 {
                continue;
            }
            if self.trail.len() == depth {
                self.trail.pop_front();
            }
            self.trail.push_back(self.position);
            self.visits.visit(to);
            return (Some((to, dir)), refused);
        }
        let back = self.trail.pop_back().map(|to| {
            let dir = unit_or(to - self.position, -c.g);
            (to, dir)
        });
        (back, true)
    }
}

//! A* against the `pathfinding` crate's A* on the Moving AI maps, same problems, same run.
//! Per problem: the median of 3 runs of each. Prints the median per-problem time of each and
//! the median of the per-problem ratios ours / pathfinding (target ≤ 1.0).
//!
//! `cargo bench -p vtolflock-planner --bench astar [-- STRIDE]` (every STRIDE-th problem,
//! default 1 = all).

use std::hint::black_box;
use std::ops::Add;
use std::path::Path;
use std::time::Instant;

use vtolflock_common::map::{Cell, load_map, load_scen};
use vtolflock_planner::astar::AStar;
use vtolflock_planner::checker::{CheckerParams, CollisionChecker};

/// f64 cost with a total order, as `pathfinding` needs `Ord + Zero`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Cost(f64);
impl Eq for Cost {}
impl PartialOrd for Cost {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Cost {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        self.0.total_cmp(&other.0)
    }
}
impl Add for Cost {
    type Output = Self;
    fn add(self, o: Self) -> Self {
        Self(self.0 + o.0)
    }
}
impl num_traits::Zero for Cost {
    fn zero() -> Self {
        Self(0.0)
    }
    fn is_zero(&self) -> bool {
        self.0 == 0.0
    }
}

fn pathfinding_astar(c: &CollisionChecker, s: Cell, g: Cell) -> Option<f64> {
    let grid = c.grid();
    let (w, h) = (grid.width() as i64, grid.height() as i64);
    let blocked = c.inflated();
    let free =
        move |x: i64, y: i64| x >= 0 && y >= 0 && x < w && y < h && !blocked[(y * w + x) as usize];
    let d = std::f64::consts::SQRT_2;
    let goal = (g.x as i64, g.y as i64);
    pathfinding::directed::astar::astar(
        &(s.x as i64, s.y as i64),
        |&(x, y)| {
            let mut out = [((0i64, 0i64), Cost(0.0)); 8];
            let mut k = 0;
            let (l, r, u, dn) = (
                free(x - 1, y),
                free(x + 1, y),
                free(x, y - 1),
                free(x, y + 1),
            );
            let mut add = |ok: bool, p: (i64, i64), cost: f64| {
                if ok {
                    out[k] = (p, Cost(cost));
                    k += 1;
                }
            };
            add(l, (x - 1, y), 1.0);
            add(r, (x + 1, y), 1.0);
            add(u, (x, y - 1), 1.0);
            add(dn, (x, y + 1), 1.0);
            add(l && u && free(x - 1, y - 1), (x - 1, y - 1), d);
            add(r && u && free(x + 1, y - 1), (x + 1, y - 1), d);
            add(l && dn && free(x - 1, y + 1), (x - 1, y + 1), d);
            add(r && dn && free(x + 1, y + 1), (x + 1, y + 1), d);
            out.into_iter().take(k)
        },
        |&(x, y)| {
            let (dx, dy) = ((x - goal.0).abs() as f64, (y - goal.1).abs() as f64);
            Cost(dx.max(dy) + (d - 1.0) * dx.min(dy))
        },
        |&p| p == goal,
    )
    .map(|(_, c)| c.0)
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn time_us(mut f: impl FnMut()) -> f64 {
    let mut v: Vec<f64> = (0..3)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e6
        })
        .collect();
    median(&mut v)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let stride: usize = std::env::args()
        .skip(1)
        .find(|a| !a.starts_with('-'))
        .and_then(|a| a.parse().ok())
        .unwrap_or(1)
        .max(1);
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/movingai");
    println!("A* per problem, median of 3 runs each; every {stride}th problem");
    println!(
        "| map | problems | ours median µs | pathfinding median µs | median ratio ours/pf | total ours s | total pf s |"
    );
    println!("|---|---|---|---|---|---|---|");
    for map in ["8room_000.map", "arena2.map"] {
        let (grid, _) = load_map(&data.join(map), 1.0)?;
        let scen = load_scen(&data.join(format!("{map}.scen")))?;
        let checker = CollisionChecker::new(grid, CheckerParams::default())?;
        let (mut ours, mut theirs, mut ratio) = (Vec::new(), Vec::new(), Vec::new());
        for s in scen.iter().step_by(stride) {
            let mut len_ours = 0.0;
            let a = time_us(|| {
                if let Ok((cells, _)) = AStar::search_cells(&checker, s.start, s.goal) {
                    len_ours = black_box(cells.len()) as f64;
                }
            });
            let mut cost_pf = None;
            let b = time_us(|| cost_pf = black_box(pathfinding_astar(&checker, s.start, s.goal)));
            let cost_pf = cost_pf.ok_or("pathfinding found no path")?;
            if (cost_pf - s.optimal_length).abs() > 1e-6 || len_ours == 0.0 {
                return Err(format!(
                    "disagreement on {map}: pf {cost_pf} vs {}",
                    s.optimal_length
                )
                .into());
            }
            ours.push(a);
            theirs.push(b);
            ratio.push(a / b);
        }
        let (ta, tb): (f64, f64) = (
            ours.iter().sum::<f64>() / 1e6,
            theirs.iter().sum::<f64>() / 1e6,
        );
        println!(
            "| {map} | {} | {:.1} | {:.1} | {:.3} | {ta:.2} | {tb:.2} |",
            ours.len(),
            median(&mut ours),
            median(&mut theirs),
            median(&mut ratio)
        );
    }
    Ok(())
}

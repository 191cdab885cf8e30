//! The Table 1 analog of the paper (docs/method.md) on the synthetic world, and the error-versus-views
//! curve (the paper's Fig. 4 left).
//!
//! Rows: Pose-DRL auto (greedy, its own stop), Pose-DRL fixed at k = the auto mode's
//! average views rounded up, the baselines Random, Max-Azim, Front, Oracle at that k,
//! Front auto (its own stop at a confidence threshold tuned on val, see
//! [`super::tune`]), plus all cameras. Columns: mafia, ultimatum, pose, maf+ult, all. Every row plays
//! the same active-sequences (10 active-views each) with the same first views.
//!
//! With a [`Flight`](super::flight::Flight) the camera travels between views: each
//! cell also has the travel per active-view, and the fixed-k baselines are compared
//! with the agent at equal flight time ([`super::equal_time`]).

use super::env::{
    ActiveSequence, ActiveViewRecord, EnvSettings, PlaySettings, Player, SequenceSpec, play,
};
use crate::algo::agent::config::Mode;
use crate::algo::agent::pose_drl::{Acting, PoseDrlAgent};
use crate::algo::front::FrontPolicy;
use crate::algo::policy::{AllCamerasPolicy, MaxAzimPolicy, OraclePolicy, Policy, RandomPolicy};
use crate::algo::rig::Rig;
use crate::sim::world::scene::mix64;
use crate::sim::world::{SceneKind, Split};

/// The table's columns.
pub const COLUMNS: [&str; 5] = ["mafia", "ultimatum", "pose", "maf+ult", "all"];

/// Which sequences are played.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct EvalConfig {
    /// Seed stream (test for the table, val for tuning).
    pub split: Split,
    /// Evaluation seeds (each draws its own start times, targets and first views).
    pub seeds: u64,
    /// Scenes per kind.
    pub scenes: u32,
    /// Active-sequences per scene and seed.
    pub sequences: u32,
    /// The environment.
    pub env: EnvSettings,
    /// Threads.
    pub threads: usize,
}

/// One cell: mean error and views over the column's active-views.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Cell {
    /// Mean error, mm/joint.
    pub error_mm: f64,
    /// Mean views taken per active-view.
    pub views: f64,
    /// Mean views fused per scored person and active-view.
    pub views_fused: f64,
    /// Mean travel between the views of an active-view, s (0 without a flight).
    pub travel_s: f64,
    /// Active-views scored.
    pub active_views: usize,
}

/// One row of the table.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Row {
    /// Model name as in the paper ("Pose-DRL-S auto", "Rand-S", ...).
    pub model: String,
    /// Cells in [`COLUMNS`] order.
    pub cells: Vec<Cell>,
    /// Per evaluation seed, the `all` error (for the spread).
    pub seed_errors: Vec<f64>,
}

impl Row {
    /// The `all` cell.
    pub fn all(&self) -> Cell {
        self.cells[4]
    }
}

/// A point of the error-versus-views curve.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct CurvePoint {
    /// Views per active-view.
    pub k: usize,
    /// Pose-DRL at fixed k, mm.
    pub agent_mm: f64,
    /// Random, mm.
    pub random_mm: f64,
    /// Max-Azim, mm.
    pub max_azim_mm: f64,
    /// Front at fixed k, mm.
    pub front_mm: f64,
    /// Oracle, mm.
    pub oracle_mm: f64,
    /// Travel per active-view of each, in the same order (agent, Random, Max-Azim,
    /// Front, Oracle), s (0 without a flight).
    pub travel_s: [f64; 5],
}

/// The evaluation's result.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct EvalReport {
    /// Single- or multi-target.
    pub mode: Mode,
    /// The k of the fixed rows.
    pub k: usize,
    /// The stop threshold of the Front auto row (mean view confidence, 0..1).
    pub front_auto_threshold: f32,
    /// The rows.
    pub rows: Vec<Row>,
    /// Error against views, all scenes.
    pub curve: Vec<CurvePoint>,
    /// The fixed-k baselines at the agent's (auto) flight time (empty without a
    /// flight).
    pub equal_time: Vec<super::equal_time::EqualTime>,
    /// What was played.
    pub config: EvalConfig,
}

impl EvalReport {
    /// The row of a model.
    pub fn row(&self, model: &str) -> Option<&Row> {
        self.rows.iter().find(|r| r.model == model)
    }

    /// The table as text (with a flight: a travel column, s per active-view, and the
    /// baselines at equal flight time).
    pub fn table(&self) -> String {
        let flying = self.config.env.flight.is_some();
        let mut s = format!(
            "{:<22} {:>6} {:>6}{} {:>10} {:>10} {:>10} {:>10} {:>10}\n",
            "model",
            "views",
            "fused",
            if flying { "  travel" } else { "" },
            COLUMNS[0],
            COLUMNS[1],
            COLUMNS[2],
            COLUMNS[3],
            COLUMNS[4]
        );
        for r in &self.rows {
            let all = r.all();
            s += &format!(
                "{:<22} {:>6.2} {:>6.2}",
                r.model, all.views, all.views_fused
            );
            if flying {
                s += &format!(" {:>7.2}", all.travel_s);
            }
            for c in &r.cells {
                s += &format!(" {:>10.1}", c.error_mm);
            }
            s += "\n";
        }
        s += &super::equal_time::table(&self.equal_time);
        s
    }

    /// The curve as text: per k, the agent at fixed k and every baseline at the same k
    /// (mm, all scenes), and the agent's ratios to Random, Max-Azim and Front. Empty
    /// without a curve.
    pub fn curve_table(&self) -> String {
        if self.curve.is_empty() {
            return String::new();
        }
        let m = self.mode.letter();
        let mut s = format!(
            "{:>3} {:>12} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8}\n",
            "k",
            format!("Pose-DRL-{m}"),
            "Random",
            "Max-Azim",
            "Front",
            "Oracle",
            "/Random",
            "/MaxAzim",
            "/Front"
        );
        for p in &self.curve {
            s += &format!(
                "{:>3} {:>12.1} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>8.3} {:>8.3} {:>8.3}\n",
                p.k,
                p.agent_mm,
                p.random_mm,
                p.max_azim_mm,
                p.front_mm,
                p.oracle_mm,
                p.agent_mm / p.random_mm,
                p.agent_mm / p.max_azim_mm,
                p.agent_mm / p.front_mm
            );
        }
        s
    }
}

/// Prepares the evaluation's active-sequences (seed-major).
pub fn sequences(cfg: &EvalConfig, rig: &Rig) -> Vec<(u64, ActiveSequence)> {
    let mut specs = Vec::new();
    for seed in 0..cfg.seeds {
        for kind in SceneKind::ALL {
            for scene in 0..cfg.scenes {
                for q in 0..cfg.sequences {
                    let key = (seed << 40)
                        ^ ((kind as u64) << 32)
                        ^ (u64::from(scene) << 8)
                        ^ u64::from(q);
                    specs.push((
                        seed,
                        SequenceSpec {
                            kind,
                            split: cfg.split,
                            scene,
                            seed: mix64(key ^ 0xE7A1),
                        },
                    ));
                }
            }
        }
    }
    parallel_map(&specs, cfg.threads, |(seed, spec)| {
        (*seed, ActiveSequence::new(*spec, rig, &cfg.env))
    })
}

/// `f` over `items` on `threads` threads, results in order.
pub fn parallel_map<I: Sync, T: Send>(
    items: &[I],
    threads: usize,
    f: impl Fn(&I) -> T + Sync,
) -> Vec<T> {
    let per = items.len().div_ceil(threads.max(1)).max(1);
    std::thread::scope(|s| {
        let handles: Vec<_> = items
            .chunks(per)
            .map(|chunk| s.spawn(|| chunk.iter().map(&f).collect::<Vec<T>>()))
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().unwrap_or_default())
            .collect()
    })
}

/// Plays every sequence with a fresh policy from `make(sequence index)`, on
/// `cfg.threads` threads.
pub fn play_every(
    seqs: &[(u64, ActiveSequence)],
    rig: &Rig,
    cfg: &EvalConfig,
    ps: &PlaySettings,
    make: &(dyn Fn(usize) -> Box<dyn Policy> + Sync),
) -> Vec<Vec<ActiveViewRecord>> {
    let idx: Vec<usize> = (0..seqs.len()).collect();
    parallel_map(&idx, cfg.threads, |&i| {
        let mut p = make(i);
        let mut player = Player::new(&cfg.env);
        play(&seqs[i].1, rig, p.as_mut(), ps, &mut player)
    })
}

/// Aggregates played records into a row (`seeds`: how many evaluation seeds `seqs`
/// were made with).
pub fn row(
    model: String,
    seqs: &[(u64, ActiveSequence)],
    played: &[Vec<ActiveViewRecord>],
    seeds: u64,
) -> Row {
    let mut sums = [(0.0, 0.0, 0.0, 0.0, 0usize); 5];
    let mut per_seed = vec![(0.0, 0usize); seeds as usize];
    for ((seed, seq), recs) in seqs.iter().zip(played) {
        let k = seq.spec().kind;
        let cols: &[usize] = match k {
            SceneKind::Mafia => &[0, 3, 4],
            SceneKind::Ultimatum => &[1, 3, 4],
            SceneKind::Pose => &[2, 4],
        };
        for r in recs {
            for &c in cols {
                sums[c].0 += r.error_mm;
                sums[c].1 += r.views() as f64;
                sums[c].2 += r.views_fused;
                sums[c].3 += r.travel_s;
                sums[c].4 += 1;
            }
            if let Some(s) = per_seed.get_mut(*seed as usize) {
                s.0 += r.error_mm;
                s.1 += 1;
            }
        }
    }
    Row {
        model,
        cells: sums
            .iter()
            .map(|&(e, v, fv, t, n)| Cell {
                error_mm: e / n.max(1) as f64,
                views: v / n.max(1) as f64,
                views_fused: fv / n.max(1) as f64,
                travel_s: t / n.max(1) as f64,
                active_views: n,
            })
            .collect(),
        seed_errors: per_seed.iter().map(|&(e, n)| e / n.max(1) as f64).collect(),
    }
}

/// The seed of the front baseline's tie-breaks in sequence `seed`'s play (shared by
/// the table and the tuning, so both play the same policy).
pub(super) fn front_seed(sequence_seed: u64) -> u64 {
    mix64(sequence_seed ^ 3)
}

/// Runs the evaluation of `agent` (its configuration gives the mode and most views);
/// the Front auto row stops at `front_auto_threshold`; each of `others` (a name and an
/// agent of the same mode) adds its greedy row "Pose-DRL-M auto (name)" after the
/// table's. `progress` is told the name of each row or curve point as it starts.
pub fn evaluate(
    agent: &PoseDrlAgent,
    others: &[(String, PoseDrlAgent)],
    rig: &Rig,
    cfg: &EvalConfig,
    curve: bool,
    front_auto_threshold: f32,
    progress: &mut dyn FnMut(&str),
) -> EvalReport {
    let acfg = agent.config().clone();
    let m = acfg.mode.letter();
    let ps = PlaySettings {
        mode: acfg.mode,
        max_views: acfg.max_views,
        multi_reward: acfg.multi_reward,
    };
    progress("sequences");
    let seqs = sequences(cfg, rig);
    let seed_of = |i: usize| seqs[i].1.spec().seed;
    let agent_with = |acting: Acting| {
        move |i: usize| -> Box<dyn Policy> {
            let mut a = agent.clone();
            a.set_acting(acting);
            a.reseed(seed_of(i));
            Box::new(a)
        }
    };
    let run = |name: &str,
               make: &(dyn Fn(usize) -> Box<dyn Policy> + Sync),
               progress: &mut dyn FnMut(&str)| {
        progress(name);
        row(
            name.to_string(),
            &seqs,
            &play_every(&seqs, rig, cfg, &ps, make),
            cfg.seeds,
        )
    };
    let auto = run(
        &format!("Pose-DRL-{m} auto"),
        &agent_with(Acting::Greedy),
        progress,
    );
    let k = (auto.all().views - 1e-9).ceil().max(1.0) as usize;
    let fixed = run(
        &format!("Pose-DRL-{m} fixed"),
        &agent_with(Acting::Fixed { views: k }),
        progress,
    );
    let random = |k: usize| {
        move |i: usize| -> Box<dyn Policy> { Box::new(RandomPolicy::new(k, mix64(seed_of(i) ^ 1))) }
    };
    let max_azim = |k: usize| {
        move |i: usize| -> Box<dyn Policy> {
            Box::new(MaxAzimPolicy::new(k, mix64(seed_of(i) ^ 2)))
        }
    };
    let front = |k: usize| {
        move |i: usize| -> Box<dyn Policy> { Box::new(FrontPolicy::new(k, front_seed(seed_of(i)))) }
    };
    let front_auto = |i: usize| -> Box<dyn Policy> {
        Box::new(FrontPolicy::auto(
            acfg.max_views,
            front_auto_threshold,
            front_seed(seed_of(i)),
        ))
    };
    let oracle = |k: usize| move |_: usize| -> Box<dyn Policy> { Box::new(OraclePolicy::new(k)) };
    let rows = vec![
        auto,
        fixed,
        run(&format!("Rand-{m}"), &random(k), progress),
        run(&format!("Max-Azim-{m}"), &max_azim(k), progress),
        run(&format!("Front-{m}"), &front(k), progress),
        run(&format!("Front-{m} auto"), &front_auto, progress),
        run(&format!("Oracle-{m}"), &oracle(k), progress),
        {
            let all_ps = PlaySettings {
                max_views: rig.len(),
                ..ps
            };
            progress("all cameras");
            let played = play_every(&seqs, rig, cfg, &all_ps, &|_| Box::new(AllCamerasPolicy));
            row(format!("All-cameras-{m}"), &seqs, &played, cfg.seeds)
        },
    ];
    // The `all` cell of a policy played on every sequence.
    let all_at = |make: &(dyn Fn(usize) -> Box<dyn Policy> + Sync)| {
        row(
            String::new(),
            &seqs,
            &play_every(&seqs, rig, cfg, &ps, make),
            cfg.seeds,
        )
        .all()
    };
    let mut rows = rows;
    for (name, other) in others {
        let other_ps = PlaySettings {
            max_views: other.config().max_views,
            multi_reward: other.config().multi_reward,
            ..ps
        };
        let name = format!("Pose-DRL-{m} auto ({name})");
        progress(&name);
        let make = |i: usize| -> Box<dyn Policy> {
            let mut a = other.clone();
            a.set_acting(Acting::Greedy);
            a.reseed(seed_of(i));
            Box::new(a)
        };
        let played = play_every(&seqs, rig, cfg, &other_ps, &make);
        rows.push(row(name, &seqs, &played, cfg.seeds));
    }
    let mut equal_time = Vec::new();
    if cfg.env.flight.is_some() {
        let travel_s = rows[0].all().travel_s;
        for (i, name) in [(2, "Rand"), (3, "Max-Azim"), (4, "Front"), (6, "Oracle")] {
            let model = format!("{name}-{m}");
            progress(&format!("{model} at equal flight time"));
            let mut play_at = |k: usize| match i {
                2 => all_at(&random(k)),
                3 => all_at(&max_azim(k)),
                4 => all_at(&front(k)),
                _ => all_at(&oracle(k)),
            };
            let known = (k, rows[i].all());
            equal_time.push(super::equal_time::at_travel(
                &model,
                travel_s,
                known,
                acfg.max_views,
                &mut play_at,
            ));
        }
    }
    let mut points = Vec::new();
    if curve {
        for k in 1..=acfg.max_views {
            progress(&format!("curve k={k}"));
            let e = |make: &(dyn Fn(usize) -> Box<dyn Policy> + Sync)| {
                let c = all_at(make);
                [c.error_mm, c.travel_s]
            };
            let [agent_mm, agent_s] = e(&agent_with(Acting::Fixed { views: k }));
            let [random_mm, random_s] = e(&random(k));
            let [max_azim_mm, max_azim_s] = e(&max_azim(k));
            let [front_mm, front_s] = e(&front(k));
            let [oracle_mm, oracle_s] = e(&oracle(k));
            points.push(CurvePoint {
                k,
                agent_mm,
                random_mm,
                max_azim_mm,
                front_mm,
                oracle_mm,
                travel_s: [agent_s, random_s, max_azim_s, front_s, oracle_s],
            });
        }
    }
    EvalReport {
        mode: acfg.mode,
        k,
        front_auto_threshold,
        rows,
        curve: points,
        equal_time,
        config: cfg.clone(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algo::agent::config::AgentConfig;
    use crate::algo::agent::network::PolicyNet;

    #[test]
    fn the_fixed_k_table_compares_the_agent_with_every_baseline_at_each_k() {
        let rig = Rig::panoptic_hd();
        let acfg = AgentConfig {
            max_views: 4,
            ..AgentConfig::paper(Mode::Single)
        };
        let net = PolicyNet::xavier(PoseDrlAgent::net_shape(&acfg, 128), 3);
        let agent = PoseDrlAgent::new(acfg, net, &rig, Acting::Greedy, 0).unwrap();
        let cfg = EvalConfig {
            split: Split::Val,
            seeds: 1,
            scenes: 1,
            sequences: 1,
            env: EnvSettings {
                active_views: 2,
                ..EnvSettings::default()
            },
            threads: 2,
        };
        let r = evaluate(&agent, &[], &rig, &cfg, true, 0.5, &mut |_| {});
        assert_eq!(
            r.curve.iter().map(|p| p.k).collect::<Vec<_>>(),
            [1, 2, 3, 4]
        );
        // One view is the shared first view: every policy errs the same.
        let p1 = r.curve[0];
        for e in [p1.random_mm, p1.max_azim_mm, p1.front_mm, p1.oracle_mm] {
            assert_eq!(e, p1.agent_mm, "{p1:?}");
        }
        // From two views on, the oracle picks the best camera for the target.
        let p2 = r.curve[1];
        assert!(
            p2.front_mm.is_finite() && p2.oracle_mm <= p2.front_mm,
            "{p2:?}"
        );
        let table = r.curve_table();
        let lines: Vec<&str> = table.lines().collect();
        assert_eq!(lines.len(), 5, "{table}");
        assert!(lines[0].contains("Front") && lines[0].contains("/Front"));
        let k1: Vec<&str> = lines[1].split_whitespace().collect();
        assert_eq!(k1[6..], ["1.000", "1.000", "1.000"], "{table}");
    }

    #[test]
    fn a_small_evaluation_has_every_row_and_the_oracle_is_lowest() {
        let rig = Rig::panoptic_hd();
        let acfg = AgentConfig::paper(Mode::Single);
        let net = PolicyNet::xavier(PoseDrlAgent::net_shape(&acfg, 128), 3);
        let agent = PoseDrlAgent::new(acfg, net, &rig, Acting::Greedy, 0).unwrap();
        let cfg = EvalConfig {
            split: Split::Val,
            seeds: 1,
            scenes: 1,
            sequences: 1,
            env: EnvSettings {
                active_views: 3,
                ..EnvSettings::default()
            },
            threads: 2,
        };
        let mut seen = Vec::new();
        let r = evaluate(&agent, &[], &rig, &cfg, false, 0.5, &mut |s| {
            seen.push(s.to_string())
        });
        assert_eq!(r.rows.len(), 8);
        assert!(seen.iter().any(|s| s == "Rand-S"));
        assert!(seen.iter().any(|s| s == "Front-S"));
        let auto = r.row("Front-S auto").unwrap().all();
        assert!((1.0..=8.0).contains(&auto.views), "{auto:?}");
        for row in &r.rows {
            assert_eq!(row.cells[4].active_views, 9, "{}", row.model);
            assert_eq!(row.cells[3].active_views, 6);
        }
        let oracle = r.row("Oracle-S").unwrap().all().error_mm;
        for name in ["Rand-S", "Max-Azim-S", "Pose-DRL-S fixed"] {
            assert!(
                oracle <= r.row(name).unwrap().all().error_mm + 1e-9,
                "{name}"
            );
        }
        assert!(r.table().contains("Max-Azim-S"));
    }
}

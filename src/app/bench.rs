//! `active-pose bench`: the latency budget of the controller. It flies the loop against
//! firmware-sim for `--cycles` cycles (as `demo` does, in real time by default) and
//! times the isolated stages in-process, then prints the budget table (stage, budget,
//! percentiles, overruns) and writes an HdrHistogram-style SVG (work against
//! percentile).

use crate::app::config::{PolicyKind, VehicleKind};
use crate::app::demo::{DemoArgs, StopAt, fly_session};
use crate::io::plot::{LineChart, Series};
use crate::rt::latency::{BudgetRow, format_table};
use crate::sim::virtual_camera::ClockMode;
use anyhow::Context;
use hdrhistogram::Histogram;
use std::hint::black_box;
use std::path::PathBuf;

/// Arguments of `bench`.
#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    /// The camera rig (default: the built-in 31 HD cameras of 160906_band1).
    #[command(flatten)]
    pub rig: crate::app::rig::RigSourceArgs,
    /// Loop cycles to fly against firmware-sim (100 Hz: 100,000 cycles are 17 min).
    #[arg(long, default_value_t = 6000, value_parser = clap::value_parser!(u64).range(100..))]
    pub cycles: u64,
    /// Vehicle.
    #[arg(long, value_enum, default_value_t = VehicleKind::Gimbal)]
    pub mode: VehicleKind,
    /// Clock speed-up of both processes (1 = real time, the budgets' setting).
    #[arg(long, default_value_t = 1.0)]
    pub time_scale: f64,
    /// Pose-DRL weights the loop flies (the shipped M policy by default).
    #[arg(long, default_value = "models/pose-drl-m-travel.safetensors")]
    pub weights: PathBuf,
    /// Controller config (default: built-in defaults, as in config/gimbal.toml); its
    /// `[policy] precision` applies to the flight and the isolated decision.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// firmware-sim's camera frame rate, frames per second, in (0, 1000] (see `demo
    /// --camera-fps`): 25, which the loop locks its deadlines to at 100 Hz.
    #[arg(long, default_value_t = crate::app::demo::LOCKABLE_CAMERA_FPS, value_parser = crate::app::demo::parse_fps)]
    pub camera_fps: f64,
    /// Iterations of each isolated stage.
    #[arg(long, default_value_t = 2000, value_parser = clap::value_parser!(u64).range(10..))]
    pub iterations: u64,
    /// Output folder (report.json, latency.svg, the simulator's log and record).
    #[arg(long, default_value = "out/bench")]
    pub out: PathBuf,
    /// Also write the report as JSON to this file.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// The bench report.
#[derive(Debug, serde::Serialize)]
pub struct BenchReport {
    /// Cycles flown.
    pub cycles: u64,
    /// Time scale of the flight.
    pub time_scale: f64,
    /// Whether the loop thread ran under SCHED_FIFO.
    pub realtime: bool,
    /// Missed deadlines in the flight.
    pub missed_deadlines: u64,
    /// Of those, misses after a late start (less than a period of work).
    pub late_start_misses: u64,
    /// Of those, misses whose cycle the host stalled (less than a period of CPU time).
    pub host_stall_misses: u64,
    /// Of those, misses during which the hypervisor stole the loop's CPU.
    pub steal_misses: u64,
    /// Of those, misses during which the whole VM stopped (the other CPUs' witnesses).
    pub vm_stall_misses: u64,
    /// The missed deadlines none of the above explains: the loop's own.
    pub own_missed_deadlines: u64,
    /// Cycles whose wall time exceeded the cycle budget.
    pub cycle_overruns: u64,
    /// Of those, cycles whose thread CPU time stayed within the budget (host stalls).
    pub host_stall_overruns: u64,
    /// Of those, cycles during whose excess the whole VM stopped (the other CPUs'
    /// witnesses).
    pub vm_stall_overruns: u64,
    /// The cycle overruns none of the above explains: the loop's own.
    pub own_cycle_overruns: u64,
    /// The loop's per-stage work against the budgets, from the flight.
    pub loop_stages: Vec<BudgetRow>,
    /// Frame capture to setpoint read by firmware-sim, stage by stage (real time).
    pub end_to_end: Vec<BudgetRow>,
    /// Setpoints matched with their read in the simulator's record.
    pub end_to_end_matched: usize,
    /// Isolated stages, timed in-process on this thread.
    pub isolated: Vec<BudgetRow>,
    /// The camera's frame rate, frames per second.
    pub camera_fps: f64,
    /// Cycles run while the deadlines were locked to the camera's frame clock.
    pub frame_locked_cycles: u64,
    /// The deadlines' moves toward the frame clock, summed as magnitudes, us.
    pub frame_lock_slew_us: f64,
    /// The newest cycle overruns of the flight, each with its stages, CPU time, page
    /// faults, context switches and cause.
    pub overruns: Vec<crate::rt::control_loop::OverrunRecord>,
}

/// One line for an overrun: where its time went and what it was put down to.
fn describe_overrun(o: &crate::rt::control_loop::OverrunRecord) -> String {
    let stages: Vec<String> = crate::msg::STAGE_NAMES
        .iter()
        .zip(o.stage_ns)
        .map(|(name, ns)| format!("{name} {:.1}", f64::from(ns) / 1000.0))
        .collect();
    let witness = o.witness_not_run_ns.map_or(String::new(), |ns| {
        format!(
            ", its CPU's witness not run for {:.1} us",
            ns as f64 / 1000.0
        )
    });
    format!(
        "overrun in cycle {} on CPU {}: {:.1} us wall, {:.1} us CPU ({} us), {} page faults, {} blocked, {} preempted{witness}: {:?}",
        o.cycle,
        o.cpu,
        o.wall_ns as f64 / 1000.0,
        o.cpu_ns as f64 / 1000.0,
        stages.join(", "),
        o.page_faults,
        o.voluntary_switches,
        o.involuntary_switches,
        o.cause
    )
}

fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 10_000_000_000, 3).expect("static bounds are valid")
}

fn row(name: &str, budget_us: u32, h: &Histogram<u64>) -> BudgetRow {
    let q = |x: f64| h.value_at_quantile(x) as f64 / 1000.0;
    let over = h
        .iter_recorded()
        .filter(|v| v.value_iterated_to() > u64::from(budget_us) * 1000)
        .map(|v| v.count_at_value())
        .sum();
    BudgetRow {
        stage: name.to_string(),
        budget_us,
        count: h.len(),
        p50_us: q(0.5),
        p90_us: q(0.9),
        p99_us: q(0.99),
        p999_us: q(0.999),
        max_us: h.max() as f64 / 1000.0,
        over_budget: over,
    }
}

/// Times `f` `n` times (after 10 warm-up calls) on the monotonic clock.
fn time(n: u64, mut f: impl FnMut()) -> Histogram<u64> {
    let mut h = histogram();
    for _ in 0..10 {
        f();
    }
    for _ in 0..n {
        let t0 = crate::platform::clock::monotonic_ns();
        f();
        let _ = h.record(
            crate::platform::clock::monotonic_ns()
                .saturating_sub(t0)
                .max(1),
        );
    }
    h
}

/// The isolated stages: what one cycle's stages do, on realistic inputs.
fn isolated(args: &BenchArgs) -> anyhow::Result<Vec<BudgetRow>> {
    use crate::msg::Observation;
    use crate::rt::control_loop::LoopConfig;
    use crate::sim::virtual_camera::{CameraConfig, CameraPose, VirtualCamera};
    use crate::sim::world::{Estimator, EstimatorParams, Scene, SceneKind, Split};
    let budgets = LoopConfig::default();
    let rig = args.rig.rig()?;
    let scene = Scene::generate(SceneKind::Mafia, Split::Test, 0, &rig);
    let est = Estimator::new(&scene, EstimatorParams::default());
    let mut camera = VirtualCamera::new(rig.clone(), scene, est, &CameraConfig::default());
    let mut slot = Box::new_uninit();
    let obs = Observation::init_in_place(&mut slot);
    camera.render(&CameraPose::Orbit(rig.angles(rig.len() / 2)), 0, obs);
    let n = args.iterations;
    let mut rows = Vec::new();

    rows.push(row(
        "observation validate",
        budgets.stage_budget_us[1],
        &time(n, || {
            black_box(obs.validate(rig.len())).ok();
        }),
    ));
    let people = (obs.people as usize).min(crate::algo::skeleton::MAX_PEOPLE);
    rows.push(time_matching(obs, people, n, budgets.stage_budget_us[2]));
    rows.push(time_fusion(obs, people, n, budgets.stage_budget_us[2]));
    rows.push(time_trajectory(&rig, n, budgets.stage_budget_us[3])?);
    rows.extend(time_decisions(
        args,
        &rig,
        obs,
        people,
        budgets.stage_budget_us[2],
    )?);
    Ok(rows)
}

/// The Hungarian matching of the `people` detections of `obs` with themselves.
fn time_matching(
    obs: &crate::msg::Observation,
    people: usize,
    n: u64,
    budget_us: u32,
) -> BudgetRow {
    let mut cost =
        [[f32::INFINITY; crate::algo::skeleton::MAX_PEOPLE]; crate::algo::skeleton::MAX_PEOPLE];
    for (r, d) in obs.detections[..people].iter().enumerate() {
        for (c, e) in obs.detections[..people].iter().enumerate() {
            cost[r][c] = crate::algo::matching::cost(&d.feature, &e.feature);
        }
    }
    row(
        "matching (Hungarian)",
        budget_us,
        &time(n, || {
            black_box(crate::algo::matching::assign(
                black_box(&cost),
                people,
                people,
                0.5,
            ));
        }),
    )
}

/// The median fusion of up to 4 of the detections' poses.
fn time_fusion(obs: &crate::msg::Observation, people: usize, n: u64, budget_us: u32) -> BudgetRow {
    let views: Vec<crate::algo::skeleton::Pose> = obs.detections[..people.min(4)]
        .iter()
        .map(|d| {
            let mut p = crate::algo::skeleton::Pose::missing();
            for (dst, s) in p.joints.iter_mut().zip(d.pose_mm.iter()) {
                *dst = nalgebra::Vector3::new(s[0], s[1], s[2]);
            }
            p
        })
        .collect();
    row(
        "fusion (median)",
        budget_us,
        &time(n, || {
            black_box(crate::algo::fusion::fuse(None, black_box(&views)));
        }),
    )
}

/// One step of the orbit planner, with a new target every 200 steps.
fn time_trajectory(
    rig: &crate::algo::rig::Rig,
    n: u64,
    budget_us: u32,
) -> anyhow::Result<BudgetRow> {
    use crate::rt::control_loop::Trajectory;
    let cfg = crate::app::config::ControllerConfig::default();
    let mut planner = crate::algo::motion::OrbitPlanner::new(
        crate::app::vehicle_travel::orbit_limits(&cfg, rig),
        rig.angles(0),
    )?;
    let mut k = 0usize;
    Ok(row(
        "trajectory step",
        budget_us,
        &time(n, || {
            k += 1;
            // A new target every 200 steps, as views come.
            let target = rig.angles((k / 200) % rig.len());
            black_box(planner.step(target, 0.01));
        }),
    ))
}

/// The policy's decision on `obs`, back to back and after 30 ms idle each time.
fn time_decisions(
    args: &BenchArgs,
    rig: &crate::algo::rig::Rig,
    obs: &crate::msg::Observation,
    people: usize,
    budget_us: u32,
) -> anyhow::Result<[BudgetRow; 2]> {
    use crate::algo::policy::{Policy, ViewEvidence, ViewState};
    let n = args.iterations;
    let cfg = match &args.config {
        Some(p) => crate::app::config::ControllerConfig::load(p)?,
        None => crate::app::config::ControllerConfig::default(),
    };
    let mut agent = crate::app::policy_file::load_agent(&args.weights, rig, cfg.policy.precision)
        .with_context(|| format!("loading {}", args.weights.display()))?;
    crate::app::vehicle_travel::give_travel(&mut agent, &cfg, rig)?;
    let features: &[f32] = match agent.needs() {
        crate::algo::policy::EvidenceNeed::MultiTarget => &obs.image_map,
        _ => &obs.crop_maps[0],
    };
    let visited = [16usize];
    let mut decide = || {
        let evidence = ViewEvidence {
            features,
            people_detected: people,
            people: &[],
            first_of_sequence: false,
            pose: None,
            confidence: None,
        };
        black_box(agent.decide(&ViewState {
            rig,
            current: 16,
            visited: &visited,
            evidence: Some(&evidence),
            oracle: None,
        }));
    };
    let back_to_back = time(n.min(500), &mut decide);
    // The loop decides once per view, after tens of ms of sleeping: the same decision
    // after 30 ms idle each time (caches and clock as the loop finds them).
    let mut idle = histogram();
    for _ in 0..n.min(100) {
        std::thread::sleep(std::time::Duration::from_millis(30));
        let t0 = crate::platform::clock::monotonic_ns();
        decide();
        let _ = idle.record(
            crate::platform::clock::monotonic_ns()
                .saturating_sub(t0)
                .max(1),
        );
    }
    Ok([
        row("policy decision", budget_us, &back_to_back),
        row("policy decision, idle", budget_us, &idle),
    ])
}

/// Runs `bench`.
pub fn run(args: &BenchArgs) -> anyhow::Result<()> {
    let demo = DemoArgs {
        mode: args.mode,
        world: crate::app::SceneArgs {
            scene: crate::sim::world::SceneKind::Mafia,
            seed: 0,
            split: crate::sim::world::Split::Test,
        },
        time_scale: args.time_scale,
        clock: ClockMode::TimeFreeze,
        camera_fps: args.camera_fps,
        policy: PolicyKind::PoseDrl,
        weights: Some(args.weights.clone()),
        views: 4,
        active_views: 1,
        config: args.config.clone(),
        store: None,
        rig: args.rig.clone(),
        skeletons: Default::default(),
        out: args.out.clone(),
        json: false,
        compare: false,
    };
    let isolated = isolated(args)?;
    eprintln!(
        "flying {} cycles against firmware-sim ({:.0} s at time scale {})...",
        args.cycles,
        args.cycles as f64 / 100.0 / args.time_scale,
        args.time_scale
    );
    let session = fly_session(&demo, StopAt::Cycles(args.cycles), false)?;
    let report = BenchReport {
        cycles: session.report.counters.cycles,
        time_scale: args.time_scale,
        realtime: session.report.realtime,
        missed_deadlines: session.report.counters.missed_deadlines,
        late_start_misses: session.report.counters.late_start_misses,
        host_stall_misses: session.report.counters.host_stall_misses,
        steal_misses: session.report.counters.steal_misses,
        vm_stall_misses: session.report.counters.vm_stall_misses,
        own_missed_deadlines: session.report.counters.own_missed_deadlines(),
        cycle_overruns: session.report.counters.cycle_overruns,
        host_stall_overruns: session.report.counters.host_stall_overruns,
        vm_stall_overruns: session.report.counters.vm_stall_overruns,
        own_cycle_overruns: session.report.counters.own_cycle_overruns(),
        loop_stages: session.report.budget_table.clone(),
        end_to_end: session.report.end_to_end_table.clone(),
        end_to_end_matched: session.report.end_to_end_matched,
        camera_fps: args.camera_fps,
        frame_locked_cycles: session.report.counters.frame_locked_cycles,
        frame_lock_slew_us: session.report.counters.frame_lock_slew_ns as f64 / 1000.0,
        isolated,
        overruns: session
            .report
            .counters
            .overrun_log
            .records()
            .copied()
            .collect(),
    };
    println!(
        "loop: {} cycles against firmware-sim at time scale {}, SCHED_FIFO {}, cycle overruns {} ({} host stalls: CPU time within budget, {} VM stalls; {} own), missed deadlines {} ({} after a late start, {} host stalls, {} steal, {} VM stalls; {} own)",
        report.cycles,
        report.time_scale,
        if report.realtime { "yes" } else { "no" },
        report.cycle_overruns,
        report.host_stall_overruns,
        report.vm_stall_overruns,
        report.own_cycle_overruns,
        report.missed_deadlines,
        report.late_start_misses,
        report.host_stall_misses,
        report.steal_misses,
        report.vm_stall_misses,
        report.own_missed_deadlines
    );
    println!(
        "frame lock: camera at {} fps, {} of {} cycles locked to its frame clock, deadlines moved {:.0} us in all",
        report.camera_fps, report.frame_locked_cycles, report.cycles, report.frame_lock_slew_us
    );
    print!("{}", format_table(&report.loop_stages));
    for o in &report.overruns {
        println!("  {}", describe_overrun(o));
    }
    println!(
        "end to end, frame capture to setpoint read by firmware-sim ({} setpoints matched):",
        report.end_to_end_matched
    );
    print!("{}", format_table(&report.end_to_end));
    println!(
        "isolated stages ({} iterations each, this thread):",
        args.iterations
    );
    print!("{}", format_table(&report.isolated));
    if let Some(path) = &args.json {
        crate::app::outputs::write_json(path, &report)?;
    }
    let svg = args.out.join("latency.svg");
    // HdrHistogram's percentile plot: x = nines (1 = p90, 2 = p99, 3 = p99.9).
    let series = report
        .loop_stages
        .iter()
        .map(|r| {
            let pts = [r.p50_us, r.p90_us, r.p99_us, r.p999_us, r.max_us];
            let xs = [0.3, 1.0, 2.0, 3.0, 4.0];
            Series::line(r.stage.clone(), xs.iter().copied().zip(pts).collect())
        })
        .collect();
    let chart = LineChart {
        title: format!("loop work by percentile ({} cycles)", report.cycles),
        x_label: "nines: 0.3 = p50, 1 = p90, 2 = p99, 3 = p99.9, 4 = max".into(),
        y_label: "work (us)".into(),
        series,
    };
    if crate::app::outputs::write_plot(&chart, &svg) {
        println!("wrote {}", svg.display());
    }
    Ok(())
}

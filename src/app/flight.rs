//! Flying a vehicle with the controller: the MAVLink start-up handshake and the control
//! loop with its iceoryx2 I/O, shared by `demo` (against firmware-sim) and `run`
//! (against real hardware).

use crate::algo::motion::{MotionState, NedFrame, Orbit, OrbitPlanner};
use crate::algo::policy::{MaxAzimPolicy, Policy, RandomPolicy};
use crate::algo::rig::{Rig, ViewAngles};
use crate::app::config::{ControllerConfig, PolicyKind, VehicleKind};
use crate::app::vehicle_travel::orbit_limits;
use crate::io::loop_io::{IceoryxObservations, OutputThread};
use crate::io::mavlink::{LinkConfig, MavlinkLink, choose_gimbal_manager};
use crate::io::transport::Transport;
use crate::io::vehicle_io::{MavlinkDrone, MavlinkGimbal};
use crate::platform::clock::{Clock, LoopNs};
use crate::rt::control_loop::{
    ControlLoop, FailsafeNotice, LoopCounters, LoopIo, OrbitSetpoint, Telemetry, VehicleIo,
};
use crate::rt::decisions::DecisionWorker;
use anyhow::bail;
use mavlink::dialects::common::MavSeverity;
use std::time::{Duration, Instant};

/// The vehicle flown: the orbital rig or the drone, behind one interface.
pub enum FlightVehicle {
    /// An orbital pan-tilt rig.
    Gimbal(MavlinkGimbal),
    /// A drone orbiting the subject.
    Drone(MavlinkDrone),
}

impl FlightVehicle {
    /// The MAVLink side shared by both.
    pub fn mavlink(&mut self) -> &mut MavlinkGimbal {
        match self {
            FlightVehicle::Gimbal(g) => g,
            FlightVehicle::Drone(d) => d.mavlink(),
        }
    }
}

impl VehicleIo for FlightVehicle {
    fn poll(&mut self, now: LoopNs) -> Telemetry {
        match self {
            FlightVehicle::Gimbal(g) => g.poll(now),
            FlightVehicle::Drone(d) => d.poll(now),
        }
    }

    fn sent_sequence(&self) -> Option<u8> {
        match self {
            FlightVehicle::Gimbal(g) => g.sent_sequence(),
            FlightVehicle::Drone(d) => d.sent_sequence(),
        }
    }

    fn send(&mut self, now: LoopNs, sp: &OrbitSetpoint) -> bool {
        match self {
            FlightVehicle::Gimbal(g) => g.send(now, sp),
            FlightVehicle::Drone(d) => d.send(now, sp),
        }
    }

    fn failsafe(&mut self, now: LoopNs, notice: FailsafeNotice) {
        match self {
            FlightVehicle::Gimbal(g) => g.failsafe(now, notice),
            FlightVehicle::Drone(d) => d.failsafe(now, notice),
        }
    }
}

/// Connects to the vehicle of `cfg.motion.vehicle` over `link_cfg` and runs the start-up
/// handshake (outside the loop): heartbeat, GIMBAL_MANAGER_INFORMATION, gimbal control,
/// attitude, and for a drone its local position ([`fly`] switches it to offboard).
/// Returns the vehicle and the angles the camera starts from.
pub fn connect(
    cfg: &ControllerConfig,
    link_cfg: &LinkConfig,
    rig: &Rig,
    clock: &dyn Clock,
) -> anyhow::Result<(FlightVehicle, ViewAngles)> {
    // A drone orbit that leaves the geofence is refused before anything is sent.
    let orbit = match cfg.motion.vehicle {
        VehicleKind::Drone => Some(drone_orbit(cfg, rig)?),
        VehicleKind::Gimbal => None,
    };
    let mut gimbal = MavlinkGimbal::new(MavlinkLink::open(link_cfg)?);
    let startup = Duration::from_secs(20);
    wait_for(
        &mut gimbal,
        clock,
        startup,
        "the vehicle's heartbeat",
        |g| g.state().autopilot_heartbeat.is_some(),
    )?;
    discover_gimbal_manager(&mut gimbal, link_cfg, clock, startup)?;
    let _ = gimbal.link_mut().take_gimbal_control();
    wait_for(&mut gimbal, clock, startup, "gimbal control", |g| {
        g.state().in_gimbal_control()
    })?;
    gimbal.keep_control(true);
    wait_for(&mut gimbal, clock, startup, "the gimbal attitude", |g| {
        g.state().gimbal_attitude.is_some()
    })?;
    let (vehicle, start) = match orbit {
        None => {
            let a = gimbal
                .state()
                .gimbal_attitude
                .map_or(rig.angles(0), |a| ViewAngles {
                    azimuth: a.yaw_rad,
                    elevation: a.pitch_rad,
                });
            (FlightVehicle::Gimbal(gimbal), a)
        }
        Some(orbit) => drone_startup(gimbal, orbit, cfg, clock, startup)?,
    };

    Ok((vehicle, start))
}

/// What a flight ended with.
pub struct Flight {
    /// The loop's counters.
    pub counters: LoopCounters,
    /// Setpoints refused before sending (limits, geofence, speed).
    pub refused: u64,
    /// Outputs the output thread could not publish.
    pub publish_errors: u64,
    /// The policy's name.
    pub policy: String,
    /// What the observation publisher monitor saw.
    pub publisher: crate::io::loop_io::PublisherStatus,
    /// Whether the loop thread ran under SCHED_FIFO (`[loop] realtime_priority`).
    pub realtime: bool,
    /// Times gimbal control was taken again after the vehicle dropped it (a reboot).
    pub control_retakes: u64,
    /// Drone only: offboard losses and re-entries in flight.
    pub offboard: Option<crate::io::vehicle_io::OffboardCounters>,
    /// What the MAVLink link counted: accepted, dropped by reason (signature
    /// rejections too), deferred.
    pub link: crate::io::mavlink::LinkCounters,
}

/// Runs the control loop on `vehicle` until `stop` says so (checked between cycles),
/// then releases gimbal control and drains the outputs. A drone is switched to offboard
/// right before the first cycle. Observations and outputs use
/// the iceoryx2 services under `prefix`; the first view is at rig camera `first`.
#[allow(clippy::too_many_arguments)] // the flight's whole context, each used once
pub fn fly(
    cfg: &ControllerConfig,
    rig: &Rig,
    clock: &dyn Clock,
    prefix: &str,
    vehicle: FlightVehicle,
    start: ViewAngles,
    first: usize,
    stop: impl FnMut(&LoopCounters) -> bool,
) -> anyhow::Result<Flight> {
    let transport = Transport::new(prefix, "controller")?;
    let (outputs_thread, outputs) = OutputThread::start(prefix)?;
    let monitor = crate::io::loop_io::PublisherMonitor::start(prefix, Duration::from_millis(500))?;
    let planner = OrbitPlanner::new(orbit_limits(cfg, rig), start)?;
    let (policy, loop_cfg) = build_policy(cfg, rig)?;
    let policy_name = policy.name().to_string();
    let observations = IceoryxObservations::new(&transport)?;
    // The loop wakes on a new frame and on a decision ready, as well as on its period.
    let decided = std::sync::Arc::new(crate::platform::doorbell::Doorbell::new()?);
    let mut wake = crate::io::loop_wake::EventWake::new(&transport, decided.clone())?;
    // The policy decides on its own thread, one priority below the loop's.
    let decisions = DecisionWorker::spawn(
        policy,
        rig.clone(),
        loop_cfg.realtime_priority.saturating_sub(1),
        cfg.policy.warm_for(),
        Some(decided),
    )?;
    let mut vehicle = vehicle;
    // The send thread writes the loop's setpoints: it runs at the loop's priority.
    vehicle
        .mavlink()
        .link_mut()
        .set_send_priority(loop_cfg.realtime_priority);
    let io = LoopIo {
        vehicle,
        observations,
        outputs,
    };
    let realtime = crate::platform::clock::set_realtime_priority(loop_cfg.realtime_priority);
    crate::platform::clock::flush_denormals_to_zero();
    // Every page mapped by now (the sample pools, the policy's weights) stays resident.
    let memory_locked = crate::platform::clock::lock_memory();
    let mut lp = ControlLoop::new(loop_cfg, rig.clone(), io, decisions, planner, start, first);
    // Own misses and overruns are checked against the hypervisor's steal count and
    // the stall witness of the loop's CPU (a VM's host).
    let steal = crate::platform::steal::StealMonitor::start();
    if let Some(m) = &steal {
        lp.check_steal(m.probe());
    }
    let period_real = Duration::try_from_secs_f64(1.0 / (cfg.control.rate_hz * clock.time_scale()))
        .unwrap_or(crate::platform::stall_witness::MAX_WITNESS_PERIOD);
    let witness = realtime
        .then(|| crate::platform::stall_witness::StallWitness::start(period_real))
        .flatten();
    if let Some(w) = &witness {
        lp.check_witness(w.probe());
    }
    if let FlightVehicle::Drone(drone) = lp.vehicle_mut() {
        // Offboard last, right before the first cycle streams: start-up work (loading
        // the policy, locking memory) sends no setpoints, and a drone in offboard
        // would take it for a stall (PX4's offboard-loss timeout is 1 s by default).
        enter_offboard(drone, cfg, clock, start, Duration::from_secs(20))?;
    }
    tracing::info!(
        rate_hz = cfg.control.rate_hz,
        realtime,
        memory_locked,
        "control loop running"
    );
    let started = format!(
        "active-pose: started, {policy_name}, {} Hz",
        cfg.control.rate_hz
    );
    lp.vehicle_mut()
        .mavlink()
        .status_text(MavSeverity::MAV_SEVERITY_INFO, &started);
    lp.run_woken(clock, &mut wake, stop);
    drop((steal, witness));
    if wake.errors() > 0 {
        tracing::warn!("{} waits on the observation event failed", wake.errors());
    }
    let counters = *lp.counters();
    let stopped = format!(
        "active-pose: stopped after {} active-views",
        counters.active_views
    );
    lp.vehicle_mut()
        .mavlink()
        .status_text(MavSeverity::MAV_SEVERITY_INFO, &stopped);

    // Shutdown: release the gimbal and drain the outputs.
    let control_retakes = lp.vehicle_mut().mavlink().control_retakes();
    let offboard = match lp.vehicle_mut() {
        FlightVehicle::Drone(d) => Some(d.offboard_counters()),
        FlightVehicle::Gimbal(_) => None,
    };
    lp.vehicle_mut().mavlink().keep_control(false);
    let _ = lp
        .vehicle_mut()
        .mavlink()
        .link_mut()
        .release_gimbal_control();
    let refused = lp.vehicle_mut().mavlink().refused();
    let link = lp.vehicle_mut().mavlink().link_mut().counters();
    let _ = wait_for(
        lp.vehicle_mut().mavlink(),
        clock,
        Duration::from_secs(2),
        "control release",
        |g| !g.state().in_gimbal_control(),
    );
    let publish_errors = outputs_thread.stop();
    Ok(Flight {
        counters,
        refused,
        publish_errors,
        policy: policy_name,
        link,
        publisher: monitor.stop(),
        realtime,
        control_retakes,
        offboard,
    })
}

/// The configured policy (a Pose-DRL agent loaded from its weights, or a baseline) and
/// the loop settings for it (the agent's own view cap applies).
pub fn build_policy(
    cfg: &ControllerConfig,
    rig: &Rig,
) -> anyhow::Result<(Box<dyn Policy>, crate::rt::control_loop::LoopConfig)> {
    let mut loop_cfg = cfg.control.clone();
    let policy: Box<dyn Policy> = match (cfg.policy.kind, &cfg.policy.weights) {
        (PolicyKind::Random, _) => Box::new(RandomPolicy::new(cfg.policy.views, cfg.policy.seed)),
        (PolicyKind::MaxAzim, _) => Box::new(MaxAzimPolicy::new(cfg.policy.views, cfg.policy.seed)),
        (PolicyKind::Front, _) => Box::new(crate::algo::front::FrontPolicy::new(
            cfg.policy.views,
            cfg.policy.seed,
        )),
        (PolicyKind::FrontAuto, _) => {
            let threshold = match cfg.policy.stop_confidence {
                Some(c) => c,
                None => crate::app::tune::FrontAutoFile::shipped()?.m.threshold,
            };
            Box::new(crate::algo::front::FrontPolicy::auto(
                loop_cfg.max_views,
                threshold as f32,
                cfg.policy.seed,
            ))
        }
        (PolicyKind::PoseDrl, Some(path)) => {
            let mut agent = crate::app::policy_file::load_agent(path, rig, cfg.policy.precision)?;
            crate::app::vehicle_travel::give_travel(&mut agent, cfg, rig)?;
            agent.reseed(cfg.policy.seed);
            loop_cfg.max_views = loop_cfg.max_views.min(agent.config().max_views);
            Box::new(agent)
        }
        (PolicyKind::PoseDrl, None) => {
            anyhow::bail!("[policy] kind = \"pose-drl\" needs `weights`")
        }
    };
    Ok((policy, loop_cfg))
}

/// The rig camera of a sequence's very first view: random in Pose-DRL, so drawn from
/// the policy seed and the scene seed (the demo and its offline twin agree on it).
pub fn first_camera(policy_seed: u64, scene_seed: u32, rig: &Rig) -> usize {
    (crate::sim::world::scene::mix64(policy_seed ^ u64::from(scene_seed)) % rig.len() as u64)
        as usize
}

/// How long discovery waits, after the first GIMBAL_MANAGER_INFORMATION, for other
/// managers to answer before choosing.
const DISCOVERY_SETTLE: Duration = Duration::from_millis(500);

/// The components asked for GIMBAL_MANAGER_INFORMATION: the configured
/// `gimbal_component` alone, or else the autopilot, component 154 and the gimbal device.
pub fn gimbal_manager_candidates(link_cfg: &LinkConfig) -> Vec<u8> {
    if let Some(c) = link_cfg.gimbal_component {
        return vec![c];
    }
    let mut asked = vec![link_cfg.target_component];
    for c in [GIMBAL_COMPONENT, link_cfg.gimbal_device_component] {
        if !asked.contains(&c) {
            asked.push(c);
        }
    }
    asked
}

/// MAV_COMP_ID_GIMBAL, where a MAVLink gimbal (and its manager) usually is.
const GIMBAL_COMPONENT: u8 = 154;

/// Finds the gimbal manager and commands it from then on: asks the candidates
/// ([`gimbal_manager_candidates`]) for GIMBAL_MANAGER_INFORMATION every second,
/// accepts it from any component of the vehicle, and [`DISCOVERY_SETTLE`] after the
/// first answer picks one with [`choose_gimbal_manager`] (a configured
/// `gimbal_component` is used as soon as it answers).
pub fn discover_gimbal_manager(
    gimbal: &mut MavlinkGimbal,
    link_cfg: &LinkConfig,
    clock: &dyn Clock,
    timeout: Duration,
) -> anyhow::Result<()> {
    const GIMBAL_MANAGER_INFORMATION: u32 = 280;
    let asked = gimbal_manager_candidates(link_cfg);
    let mut next_ask = Instant::now();
    let mut first_heard = None;
    let mut chosen = None;
    let names: Vec<String> = asked.iter().map(u8::to_string).collect();
    let what = format!(
        "GIMBAL_MANAGER_INFORMATION (asked of component {})",
        names.join(" and ")
    );
    wait_for(gimbal, clock, timeout, &what, |g| {
        if Instant::now() >= next_ask {
            for &c in &asked {
                let _ = g.link_mut().request_message(c, GIMBAL_MANAGER_INFORMATION);
            }
            next_ask = Instant::now() + Duration::from_secs(1);
        }
        let heard = &g.state().gimbal_managers;
        if let Some(c) = link_cfg.gimbal_component {
            chosen = heard.get(c).map(Ok);
        } else if !heard.is_empty()
            && first_heard.get_or_insert_with(Instant::now).elapsed() >= DISCOVERY_SETTLE
        {
            chosen = Some(choose_gimbal_manager(
                heard,
                link_cfg.gimbal_device_component,
                link_cfg.target_component,
            ));
        }
        chosen.is_some()
    })?;
    let manager = match chosen {
        Some(Ok(m)) => m,
        Some(Err(e)) => bail!("choosing the gimbal manager: {e}"),
        None => bail!("no gimbal manager was chosen"),
    };
    tracing::info!(
        component = manager.component,
        gimbal_device_id = manager.gimbal_device_id,
        configured = link_cfg.gimbal_component.is_some(),
        "gimbal manager found"
    );
    gimbal.use_gimbal_manager(manager.component);
    Ok(())
}

/// Services the link until `done` holds or `timeout` (real time) passes. The timeout's
/// error says how many frames the signature checks rejected, if any (a wrong key).
pub fn wait_for(
    gimbal: &mut MavlinkGimbal,
    clock: &dyn Clock,
    timeout: Duration,
    what: &str,
    mut done: impl FnMut(&mut MavlinkGimbal) -> bool,
) -> anyhow::Result<()> {
    let t0 = Instant::now();
    while !done(gimbal) {
        if t0.elapsed() > timeout {
            let c = gimbal.link_mut().counters();
            let r = c.signature_rejects;
            let signing = if r.total() > 0 {
                format!(
                    "; the MAVLink signature checks rejected {} frames ({} unsigned, {} bad signature, {} stale timestamp): check [mavlink] signing and signing_key against the vehicle's",
                    r.total(),
                    r.unsigned,
                    r.bad_signature,
                    r.stale_timestamp
                )
            } else {
                String::new()
            };
            bail!(
                "timed out after {:.1} s waiting for {what} ({} messages accepted from the vehicle){signing}",
                timeout.as_secs_f64(),
                c.accepted
            );
        }
        gimbal.service(clock.now().get());
        std::thread::sleep(Duration::from_millis(5));
    }
    Ok(())
}

/// The drone's orbit: about the rig's sphere centre at `[motion] radius_m`, in the NED
/// frame whose origin is the floor under the subject. Refused when it leaves the
/// geofence at an elevation the planner may fly ([`orbit_limits`],
/// [`ControllerConfig::check_drone_orbit`]); the message names the keys and values.
pub fn drone_orbit(cfg: &ControllerConfig, rig: &Rig) -> anyhow::Result<Orbit> {
    let c = rig.sphere().centre_mm;
    let frame = NedFrame {
        origin_mm: nalgebra::Vector3::new(c.x, 0.0, c.z),
    };
    let orbit = Orbit::from_sphere(&frame, &c, cfg.motion.radius_m * 1000.0)?;
    let limits = orbit_limits(cfg, rig);
    cfg.check_drone_orbit(
        -orbit.centre_ned[2],
        limits.elevation_min,
        limits.elevation_max,
    )
    .map_err(anyhow::Error::msg)?;
    Ok(orbit)
}

/// Drone start-up (outside the loop): wait for the local position. Returns the vehicle
/// and the angles the drone starts from; [`fly`] switches it to offboard.
fn drone_startup(
    gimbal: MavlinkGimbal,
    orbit: Orbit,
    cfg: &ControllerConfig,
    clock: &dyn Clock,
    timeout: Duration,
) -> anyhow::Result<(FlightVehicle, ViewAngles)> {
    let mut drone = MavlinkDrone::new(gimbal, orbit, cfg.motion.geofence, cfg.motion.max_speed_m_s);
    drone.reenter_offboard(cfg.motion.reenter_offboard);
    wait_for(drone.mavlink(), clock, timeout, "LOCAL_POSITION_NED", |g| {
        g.state().local_position.is_some()
    })?;
    let p = drone
        .mavlink()
        .state()
        .local_position
        .map(|l| l.position_ned_m)
        .unwrap_or_default();
    let (start, _) = drone.orbit().angles_of([p.x, p.y, p.z]);
    Ok((FlightVehicle::Drone(drone), start))
}

/// Streams the orbit point `start` until the vehicle's heartbeat shows offboard mode:
/// after 1.5 s of stream (PX4 needs a setpoint stream > 2 Hz for 1 s before it accepts
/// offboard) it asks for the switch, once, if `allow_offboard`. Returns when a heartbeat
/// received after the stream began shows offboard.
fn enter_offboard(
    drone: &mut MavlinkDrone,
    cfg: &ControllerConfig,
    clock: &dyn Clock,
    start: ViewAngles,
    timeout: Duration,
) -> anyhow::Result<()> {
    let t0 = clock.now();
    let t_real = Instant::now();
    let mut asked = false;
    loop {
        let now = clock.now();
        drone.mavlink().service(now.get());
        drone.send_orbit(now.get(), &MotionState::at_rest(start));
        // Only a heartbeat sent after the stream began tells the mode now.
        let offboard = drone
            .mavlink()
            .state()
            .autopilot_heartbeat
            .is_some_and(|h| h.received_ns >= t0.get() && h.is_px4_offboard());
        if offboard {
            // The loop's offboard watch starts from this heartbeat: a loss before the
            // first cycle is a loss.
            drone.entered_offboard();
            return Ok(());
        }
        if now.saturating_sub(t0) > 1_500_000_000 && !asked && cfg.motion.allow_offboard {
            drone.mavlink().link_mut().set_offboard_mode()?;
            asked = true;
        }
        if t_real.elapsed() > timeout {
            bail!(
                "timed out waiting for the drone to enter offboard mode (allow_offboard = {}: if false, switch it yourself)",
                cfg.motion.allow_offboard
            );
        }
        clock.sleep_until(now + 50_000_000);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn discovery_asks_the_autopilot_and_154_unless_a_manager_is_configured() {
        let mut c = LinkConfig::default();
        assert_eq!(gimbal_manager_candidates(&c), vec![1, 154]);
        c.gimbal_device_component = 155;
        assert_eq!(gimbal_manager_candidates(&c), vec![1, 154, 155]);
        c.gimbal_component = Some(7);
        assert_eq!(gimbal_manager_candidates(&c), vec![7]);
    }
}

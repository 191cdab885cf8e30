//! The loop's I/O sides: the vehicle (telemetry in, setpoints out), the observations
//! in, and the outputs (fused estimates and timings); the product and the tests plug in
//! their own implementations.

use crate::algo::rig::ViewAngles;
use crate::msg::{FusedEstimate, Observation, StageTimings};
use crate::platform::clock::LoopNs;
use crate::rt::control_loop::failsafe::FailsafeNotice;

/// What the vehicle reports, as the loop needs it.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Telemetry {
    /// Current camera viewpoint about the rig centre, if known.
    pub angles: Option<ViewAngles>,
    /// Current (azimuth, elevation) rates, rad/s.
    pub rates: [f64; 2],
    /// Whether setpoints may be streamed: the vehicle's heartbeat is fresh (within
    /// T_hb) and it takes them (the gimbal: we hold control; the drone: armed).
    pub alive: bool,
    /// Whether the vehicle flies the setpoints streamed (the gimbal: as `alive`; the
    /// drone: in offboard mode). While it does not, the trajectory restarts at rest from
    /// the vehicle's position every cycle and no view is taken, so the stream picks up
    /// from where the vehicle is, without a jump, when it follows again.
    pub following: bool,
}

/// The setpoint the loop commands: the trajectory's viewpoint, rates and accelerations.
pub type OrbitSetpoint = crate::algo::motion::MotionState;

/// The vehicle side: MAVLink in the product, an in-process model in tests.
pub trait VehicleIo {
    /// Reads telemetry without blocking, at `now` of the loop's clock.
    fn poll(&mut self, now: LoopNs) -> Telemetry;
    /// Sends a setpoint without blocking; the implementation enforces limits and the
    /// geofence and returns false (sending nothing) for a setpoint it must refuse.
    fn send(&mut self, now: LoopNs, sp: &OrbitSetpoint) -> bool;
    /// The MAVLink sequence number of the last frame sent (to match a setpoint with its
    /// receipt at the vehicle), if the transport numbers frames.
    fn sent_sequence(&self) -> Option<u8> {
        None
    }
    /// Reports a failsafe entered or left (MAVLink: a STATUSTEXT a ground station
    /// shows); called once per change, within the cycle, so it must neither block nor
    /// allocate. Default: nothing.
    fn failsafe(&mut self, _now: LoopNs, _notice: FailsafeNotice) {}
}

/// The observation side: iceoryx2 in the product.
pub trait ObservationIo {
    /// Takes in everything pending and keeps only the newest; true if a new one
    /// arrived since the last call. Never blocks.
    fn receive(&mut self) -> bool;
    /// The newest observation received so far, read in place.
    fn current(&self) -> Option<&Observation>;
    /// Observations received but replaced by a newer one inside [`Self::receive`]
    /// (never shown to the loop), since the start. The loop does not count them as
    /// lost frames. Default: none.
    fn superseded(&self) -> u64 {
        0
    }
    /// Whether [`Self::lend_current`] keeps an observation in place: its memory neither
    /// reused nor moved while newer ones arrive, so the decision worker can read its
    /// feature map there. A source that reuses one buffer does not; the loop then
    /// copies the map a decision reads. Default: false.
    const LENDS: bool = false;
    /// Keeps the current observation as it is (see [`Self::LENDS`]) until
    /// [`Self::release_lent`]; [`Self::current`] is then `None` until the next one
    /// arrives. At most one is lent at a time. Default: nothing.
    fn lend_current(&mut self) {}
    /// Ends the lending of [`Self::lend_current`]. Default: nothing.
    fn release_lent(&mut self) {}
}

/// The output side: iceoryx2 publishers in the product.
pub trait OutputIo {
    /// A finished active-view.
    fn fused(&mut self, estimate: &FusedEstimate);
    /// One cycle's timings.
    fn timings(&mut self, timings: &StageTimings);
}

/// The loop's three I/O sides.
#[derive(Debug)]
pub struct LoopIo<V, O, S> {
    /// Telemetry in, setpoints out.
    pub vehicle: V,
    /// Observations in.
    pub observations: O,
    /// Fused estimates and timings out.
    pub outputs: S,
}

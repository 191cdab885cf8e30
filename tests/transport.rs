//! iceoryx2 transport: observations written in place arrive intact, the newest wins,
//! prefixes keep vehicles apart, and a late subscriber gets the last sample.

use active_pose::io::loop_io::IceoryxObservations;
use active_pose::io::transport::{Transport, topic};
use active_pose::msg::Observation;
use active_pose::rt::control_loop::ObservationIo;
use iceoryx2::port::update_connections::UpdateConnections;

fn publish(
    publisher: &iceoryx2::port::publisher::Publisher<
        iceoryx2::prelude::ipc::Service,
        Observation,
        (),
    >,
    seq: u64,
) {
    let mut sample = publisher.loan_uninit().unwrap();
    let obs = Observation::init_in_place(sample.payload_mut());
    obs.sequence = seq;
    obs.capture_ns = 1000 + seq;
    obs.publish_ns = 2000 + seq;
    obs.people = 1;
    obs.detections[0].confidence = 0.75;
    obs.detections[0].bbox = [1.0, 2.0, 3.0, 4.0];
    obs.crop_maps[0][12345] = seq as f32;
    obs.image_map[99] = -1.5;
    // SAFETY: init_in_place initialised the whole payload.
    unsafe { sample.assume_init() }.send().unwrap();
}

fn prefix(tag: &str) -> String {
    format!("ap-transport-{tag}-{}", std::process::id())
}

#[test]
fn observations_arrive_intact_and_the_newest_wins() {
    let p = prefix("newest");
    let tx = Transport::new(&p, "camera").unwrap();
    let rx = Transport::new(&p, "controller").unwrap();
    let publisher = tx.publisher::<Observation>(topic::OBSERVATION).unwrap();
    let mut obs = IceoryxObservations::new(&rx).unwrap();
    assert!(!obs.receive());
    for seq in 0..5 {
        publish(&publisher, seq);
    }
    assert!(obs.receive());
    let o = obs.current().unwrap();
    assert_eq!(o.sequence, 4, "the newest sample wins");
    assert_eq!(o.validate(31), Ok(()));
    assert_eq!(o.crop_maps[0][12345], 4.0);
    assert_eq!(o.image_map[99], -1.5);
    assert_eq!(o.detections[0].bbox, [1.0, 2.0, 3.0, 4.0]);
    assert!(!obs.receive(), "nothing new");
    assert_eq!(
        obs.current().unwrap().sequence,
        4,
        "the current sample stays readable"
    );
    assert_eq!(tx.publishers::<Observation>(topic::OBSERVATION).unwrap(), 1);
}

#[test]
fn prefixes_keep_two_vehicles_apart() {
    let (a, b) = (prefix("a"), prefix("b"));
    let ta = Transport::new(&a, "camera").unwrap();
    let tb = Transport::new(&b, "controller").unwrap();
    let publisher = ta.publisher::<Observation>(topic::OBSERVATION).unwrap();
    let mut obs = IceoryxObservations::new(&tb).unwrap();
    publish(&publisher, 1);
    assert!(!obs.receive());
    assert!(obs.current().is_none());
}

#[test]
fn a_late_subscriber_gets_the_last_sample() {
    let p = prefix("late");
    let tx = Transport::new(&p, "camera").unwrap();
    let publisher = tx.publisher::<Observation>(topic::OBSERVATION).unwrap();
    publish(&publisher, 7);
    let rx = Transport::new(&p, "controller").unwrap();
    let mut obs = IceoryxObservations::new(&rx).unwrap();
    // History is delivered when the subscriber connects; poll until it is there.
    let t0 = std::time::Instant::now();
    while !obs.receive() {
        assert!(
            t0.elapsed() < std::time::Duration::from_secs(5),
            "history never arrived"
        );
        publisher.update_connections().unwrap();
    }
    assert_eq!(obs.current().unwrap().sequence, 7);
}

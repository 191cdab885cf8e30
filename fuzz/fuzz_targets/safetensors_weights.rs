//! Arbitrary bytes into the policy weight loaders: [`PolicyNet::from_safetensors`]
//! (the network of a fixed shape, as `PolicyNet::load` reads it) and
//! [`agent_from_bytes`] (a whole policy file as `load_agent` reads it for `eval`,
//! `demo`, `run` and `bench`: the metadata's `agent_config` and `channels` fix the
//! shape, then the tensors are checked against it).
//!
//! A valid file of the real architecture is over 2 MB (the hidden layers are fixed),
//! far beyond what a fuzzer mutates, so what this reaches is the header, the metadata
//! and agent configuration, the tensor names, dtypes, shapes and offsets.
//!
//! Properties: never panics (nor aborts on a huge allocation); a loaded network has
//! exactly the expected shape, only finite weights, and a finite output for a zero
//! input; every error formats.

#![no_main]

use active_pose::algo::agent::network::{NetShape, PolicyNet};
use active_pose::app::policy_file::agent_from_bytes;
use active_pose::algo::rig::Rig;
use libfuzzer_sys::fuzz_target;
use std::path::Path;
use std::sync::OnceLock;

/// The smallest shape the network accepts: a 1 x 7 x 7 map and a 2-vector.
const SMALL: NetShape = NetShape {
    channels: 1,
    height: 7,
    width: 7,
    vector: 2,
};

fn rig() -> &'static Rig {
    static RIG: OnceLock<Rig> = OnceLock::new();
    RIG.get_or_init(Rig::panoptic_hd)
}

fuzz_target!(|data: &[u8]| {
    match PolicyNet::from_safetensors(data, &SMALL) {
        Ok((mut net, _metadata)) => {
            assert_eq!(net.shape(), SMALL);
            for (name, shape, values) in net.tensors() {
                assert_eq!(values.len(), shape.iter().product::<usize>(), "{name}");
                assert!(values.iter().all(|v| v.is_finite()), "{name}");
            }
            let out = net
                .forward(&[0.0; 49], &[0.0; 2])
                .expect("input of the network's own shape");
            assert!(out.view.iter().all(|v| v.is_finite()) && out.p_stop.is_finite());
        }
        Err(e) => drop(e.to_string()),
    }
    match agent_from_bytes(data, Path::new("fuzz.safetensors"), rig()) {
        Ok(agent) => assert!(agent.config().validate().is_ok()),
        Err(e) => drop(format!("{e:#}")),
    }
});

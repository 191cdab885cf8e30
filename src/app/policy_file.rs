//! Policy files: a Pose-DRL weights file (safetensors, with the agent configuration in
//! its metadata) loaded as a network or as a greedy agent for a rig, validated, never
//! panicking on a bad file.

use crate::algo::agent::network::{PolicyNet, Precision};
use crate::algo::agent::{Acting, PoseDrlAgent};
use crate::algo::rig::Rig;
use crate::train::reinforce::agent_config_of;
use anyhow::Context;
use std::path::Path;

/// Loads a policy file into a greedy agent for `rig` (its mode and settings come from
/// the file's metadata) with its dense weights stored at `precision`; see
/// [`agent_from_bytes`].
pub fn load_agent(path: &Path, rig: &Rig, precision: Precision) -> anyhow::Result<PoseDrlAgent> {
    let (net, cfg) = load_net(path, precision)?;
    Ok(PoseDrlAgent::new(cfg, net, rig, Acting::Greedy, 0)?)
}

/// Loads a Pose-DRL weights file as a bare network with its dense weights stored at
/// `precision`, with the agent configuration that its metadata records (which fixes
/// the state layout, so the network's shape).
pub fn load_net(
    path: &Path,
    precision: Precision,
) -> anyhow::Result<(PolicyNet, crate::algo::agent::AgentConfig)> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let (mut net, cfg) = net_from_bytes(&bytes, path)?;
    net.set_precision(precision).with_context(|| {
        format!(
            "loading {} at precision {}",
            path.display(),
            precision.name()
        )
    })?;
    Ok((net, cfg))
}

/// Builds a greedy agent for `rig` from the bytes of a policy file
/// ([`net_from_bytes`]). `path` names the file in errors. Never panics.
pub fn agent_from_bytes(bytes: &[u8], path: &Path, rig: &Rig) -> anyhow::Result<PoseDrlAgent> {
    let (net, cfg) = net_from_bytes(bytes, path)?;
    Ok(PoseDrlAgent::new(cfg, net, rig, Acting::Greedy, 0)?)
}

/// The network and agent configuration in the bytes of a policy file: the safetensors
/// metadata gives the agent's configuration (`agent_config`, validated) and the
/// feature channels (`channels`), which fix the network shape the tensors must have
/// ([`PolicyNet::from_safetensors`]). `path` names the file in errors. Never panics.
pub fn net_from_bytes(
    bytes: &[u8],
    path: &Path,
) -> anyhow::Result<(PolicyNet, crate::algo::agent::AgentConfig)> {
    let (_, meta) = safetensors::SafeTensors::read_metadata(bytes)
        .map_err(|e| anyhow::anyhow!("{}: not a safetensors file: {e}", path.display()))?;
    let meta = meta.metadata().clone().unwrap_or_default();
    let cfg = agent_config_of(&meta, path)?;
    let channels: usize = meta
        .get("channels")
        .map(|s| s.parse())
        .transpose()
        .with_context(|| format!("{}: metadata `channels` is not a number", path.display()))?
        .unwrap_or(crate::msg::FEATURE_C);
    let shape = PoseDrlAgent::net_shape(&cfg, channels);
    let (net, _) = PolicyNet::from_safetensors(bytes, &shape)
        .with_context(|| format!("loading {}", path.display()))?;
    Ok((net, cfg))
}

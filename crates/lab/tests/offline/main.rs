//! Research protocols offline on real data: ETH-80 and the RGB-D Object Dataset through the learners,
//! teaching and observation sessions and `lore-lab eval`, on features extracted once per build with the real
//! model and cached in the build's scratch directory. Tests skip without `../shared/data`.

mod augment_eth80;
mod eval_protocols;
mod features;
mod observe_eth80;
mod soinn_eth80;
mod teach_eth80;

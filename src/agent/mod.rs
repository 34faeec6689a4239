//! The learned controller's pure parts: the observation, the reward and the policy interface.
//!
//! Nothing here names tch: networks, training and the replay buffer come in their own modules.

pub mod observation;
pub mod policy;
pub mod reward;

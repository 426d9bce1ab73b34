//! Learning from the expert: rollouts and their labels (`rollouts`), tensors from labelled
//! steps (`batch`, with the pooled encoder's view cache in `pooled`), the loss term by term
//! (`loss`, with the actor-critic term in `actor_critic` over `vtrace`), one optimiser update (`trainer`, with RMSprop in one pass in `rmsprop`) and a whole run with its checkpoints,
//! evaluations and curves (`run`).

pub mod actor_critic;
pub mod batch;
pub mod loss;
pub mod pooled;
pub mod pretrain;
pub mod rmsprop;
pub mod rollouts;
pub mod run;
pub mod trainer;
pub mod vtrace;

"""Stage `fit`: the neural causal model (NCM) that turns a discovered graph into causal weights W.

The NCM predicts the long-term return of every reward component from (s_t, a_t) through the discovered
`CausalGraph`, and W[j, k] = how much action j moves the predicted return of component k.

Models (`NCMConfig.model`):

* `gnn` (C2-Net's GNN-NCM). The graph is unrolled over `horizon` H steps: nodes are the states
  s_t..s_t+H, the actions a_t..a_t+H-1 and the rewards r_t..r_t+H-1; each discovered edge j -> i is
  copied into every step (input j at step h -> output i at step h, where output `next_x` at step h
  *is* state node x at step h+1) and all copies share one parameter. Only s_t and a_t are observed:
  future actions enter at their dataset mean (standardised value 0), because the Monte Carlo target
  already averages over the behaviour policy's future actions; future states and rewards are latent.
  Node v starts as h_v = value_v * p_var(v) + e_var(v) + e_step(v): a per-variable linear projection of
  its scalar (standardised) value into the shared hidden space, a learned per-variable embedding and a
  step embedding (unobserved nodes have value 0). `layers` rounds of message passing follow, along the
  causal direction only: m_e = omega_e * Dense_l(h_src), h_v <- ReLU(Dense'_l(h_v) + sum_e m_e / sqrt(indeg v))
  (aggregation with segment_sum over static senders/receivers, no padding, or off-CPU as one contraction
  with the round's weighted adjacency, the same sum in fewer bytes: `GNN.aggregation`; only the nodes and messages
  that the readout depends on are computed, and the first round's Dense layers in factored form, see
  `GNN`: the same function in fewer FLOPs, which `benchmarks/ncm_speed.py` measures). omega_e is the
  edge's learnable causal weight w_e (init `edge_init` = 0.1: Adam moves a parameter by about lr per
  step whatever its gradient, so a small start lets the L1 term take an unneeded edge to 0 within a
  few hundred steps, where from 1 it would take thousands); with `state_conditioned` it is w_e * 2 sigmoid(MLP([h0_src,
  h0_dst])) (the MLP's last layer starts at 0, so the gate starts at 1 and |omega_e| <= 2 |w_e|, which
  keeps the L1 penalty on w_e meaningful). The readout MLP scores the concatenated final embeddings of
  every reward node and of the step-H state nodes and outputs one return per reward component.
  Requires layers >= horizon so a_t can reach the last step.
* `attention` (baseline, after Yu et al., IJCAI 2023, "Explainable RL via a causal world model"): each
  output node attends over its candidate parents; its query is its embedding plus an encoding of the
  action vector (action-queried), keys/values come from the parents' embeddings. The attention weights
  are the causal weights. They sum to 1 per output, so an L1 penalty would be constant: `lambda_sparse`
  multiplies their mean entropy instead (which favours few parents).
* `mlp` (baseline): an MLP scores every candidate edge from the two endpoint embeddings (from the source
  value too when `state_conditioned`) into a gate in (0, 1); each output's embedding is an MLP of its
  gated parent values and its own embedding; no message passing. `lambda_sparse` multiplies sum(gates).
  The baselines are one-step models (horizon must be 1). Both use the same readout, loss and training.

Loss: MSE between predicted and Monte Carlo returns (both standardised per component, so components of
different scale weigh equally) + lambda_sparse * the sparsity term above. AdamW (`weight_decay` on all
parameters) keeps the scale that an edge weight could hand to the next linear layer from escaping the
L1 penalty for free. Inputs are standardised with the training-set mean/std.

Mixed precision (`NCMConfig.train_dtype="bfloat16"`, gnn only): while training, the GNN's node arrays,
messages and readout are computed in bfloat16 with float32 parameters, optimizer and loss, which halves
the bytes that bound a GPU training step; validation, predictions and W are computed in float32.

Training is one jitted function: `lax.scan` over epochs, each a `lax.scan` over shuffled minibatches
(the remainder of an epoch is dropped); `jax.vmap` over PRNG keys (and lambda_sparse / lr) trains an
ensemble in one call. `fit_ncm` holds out `val_fraction` of the episodes for the validation curve.

Mapping rule (what the correction stage reads): W[j, k](s) = d E[G_k | s, a] / d a_j, the gradient of
the predicted (de-standardised) return of component k w.r.t. action j, in return units per action
unit, averaged over the ensemble members. It is signed: raising a helpful action raises the predicted
return (W > 0), raising a harmful one lowers it (W < 0); an action without a path to the outputs in
the graph gets exactly 0. `weights_fn(params, obs)` evaluates it at the behaviour policy's mean action
(pass `action` to evaluate elsewhere); `precomputed_weights` is the average marginal effect: W at each
transition's own (s_t, a_t), averaged over (a random subset of `weight_samples` rows of) the training
data. `edge_weights[j, i]` is each model's edge strength (|omega|, attention weight or gate; always >= 0)
averaged over the same rows and the ensemble; `evaluation` normalises it per output. The weight
functions call an ungated GNN split (`GNN.__call__`): the same function, whose derivative w.r.t. the
actions then skips every node that does not depend on them (`benchmarks/state_weight_cost.py`
measures the saving).

Modules, each importing only those above it: `config` (NCMConfig), `topology` (the unrolled graph,
also as a `jraph.GraphsTuple`), `schedule` (which nodes each round computes), `layers` (readout,
rank-one Dense, message sum), `gnn`, `models` (the baselines and `build_model`), `normalizer`,
`training` (loss, step, epochs), `weights` (the weight functions), `fitted` (FittedNCM and its file)
and `fit` (fit_ncm).
"""

from __future__ import annotations

from c2net_jax.ncm.config import MODELS, TRAIN_DTYPES, NCMConfig
from c2net_jax.ncm.fit import check_compatible, fit_ncm, fit_ncm_sweep
from c2net_jax.ncm.fitted import FittedNCM
from c2net_jax.ncm.gnn import GNN
from c2net_jax.ncm.layers import Readout
from c2net_jax.ncm.models import Attention, MLPScored, build_model
from c2net_jax.ncm.normalizer import Normalizer
from c2net_jax.ncm.topology import NoActionRewardPath, Topology, build_topology, graphs_tuple
from c2net_jax.ncm.training import make_step_fn, make_train_fn, member_keys
from c2net_jax.ncm.weights import (
  make_batch_weight_vector_fn,
  make_member_weights_fn,
  make_predict_fn,
  make_weight_vector_fn,
  make_weights_fn,
)

__all__ = [
  "GNN",
  "MODELS",
  "TRAIN_DTYPES",
  "Attention",
  "FittedNCM",
  "MLPScored",
  "NCMConfig",
  "NoActionRewardPath",
  "Normalizer",
  "Readout",
  "Topology",
  "build_model",
  "build_topology",
  "check_compatible",
  "fit_ncm",
  "fit_ncm_sweep",
  "graphs_tuple",
  "make_batch_weight_vector_fn",
  "make_member_weights_fn",
  "make_predict_fn",
  "make_step_fn",
  "make_train_fn",
  "make_weight_vector_fn",
  "make_weights_fn",
  "member_keys",
]

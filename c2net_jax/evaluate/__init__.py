"""Stage `evaluate`: the corrected policy against the uncorrected one, paired, with statistics.

- `correct`: the C2-Net action correction (`correct_action`), a pure function inside the rollout,
  and a corrected policy as one function (`correct_policy_fn`).
- `rollout`: the paired rollout of every (lambda, tau) arm in one compiled call (`rollout_for`).
- `sweep`: the lambda x tau grid, chosen on validation seeds and reported on held-out seeds.
- `controls`: placebo weightings beside the causal one, and whether a gain is attributable to W.
- `stats`: paired and Welch t-tests, Cohen's d and confidence intervals.
- `gym`: a policy's return in Gymnasium's own MuJoCo env.
"""

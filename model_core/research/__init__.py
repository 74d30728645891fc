"""The research side: training (`train`), scoring against baselines and ablations (`evaluate`,
`baselines`, `features`, `metrics`), speed (`bench`) and motion quality beside real motion
(`quality`, `interaction_quality`, `prior_eval`). None of it runs when an animator generates."""

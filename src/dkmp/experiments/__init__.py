"""The paper's experiments: Table I over repetitions, studies, baselines, plots."""

"""Expert selectors: multi-head VBLL, selection rules and the baselines (paper section IV)."""

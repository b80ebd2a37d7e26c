"""Reward models: MR, Preference Transformer, PrefMMT, PrefMoE and the controls, behind one interface."""

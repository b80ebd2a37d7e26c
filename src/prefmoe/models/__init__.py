"""Reward models: MR, Preference Transformer, PrefMMT, PrefMoE and the controls, behind one interface.

Equation numbers in comments follow the paper's LaTeX source (Eqs. 1-2 Bradley-Terry, 3-4 embeddings, 5-6 router,
7-8 cross-attention, 9-11 expert and mixture rewards, 12-13 load balance). Build a model by name with
`prefmoe.models.registry.build_model(name, config, obs_dim, act_dim)`; configs and presets are in `config.py`.
"""

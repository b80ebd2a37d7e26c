"""bench: speed benchmarks and the baselines they measure against (CORL's plain IQL update), in one place.

It sits after `experiments` in the one-way flow: it imports the layers it times (models, training, relabel, rl),
the library's pipeline never imports it, and only the CLI (`prefmoe bench speed`) and benchmarks/ do.
"""

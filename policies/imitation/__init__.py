"""Behaviour cloning on a frozen encoder, shared by the built-in agents that learn from demos.

``batches`` (which samples a step sees), ``features`` (frozen-encoder outputs computed once,
and per-episode reuse of frame representations), ``objective`` (the masked imitation loss),
``policy_files`` (checkpoints: trained tensors in safetensors, the encoder by reference),
``training`` (optimiser state, validation through the harness, selection, the epoch loop)
and ``distributed`` (device, mixed precision, data-parallel processes). Each agent
package (``adapters``, ``single_task``) keeps its own configuration, model and training loop.
"""

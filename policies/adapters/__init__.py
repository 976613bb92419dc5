"""The reference agent: task-conditioned adapters in a frozen ViT, one multi-task policy."""

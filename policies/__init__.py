"""Built-in agents (installed as ``cortexmt.policies``); none ship yet."""

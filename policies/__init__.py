"""Built-in agents (installed as ``cortexmt.policies``), registered through the same
``cortexmt.agents`` entry points a third-party package uses."""

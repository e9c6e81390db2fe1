"""Task registry: robots, maps and the paper's seven tasks (see issue 3; none registered yet)."""


def list_tasks() -> list[str]:
  return []

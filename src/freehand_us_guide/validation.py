"""Parameter checks shared by every config: the message names the parameter and its range."""


def check_range(name: str, value, low, high) -> None:
    """Raise ValueError unless low <= value <= high."""
    if not low <= value <= high:
        raise ValueError(f"parameter '{name}' = {value} is outside the allowed range [{low}, {high}]")

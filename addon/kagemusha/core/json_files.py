"""Reading the small JSON files users write (edit files, skeleton maps) with errors that say what is wrong."""
import json


def load_json(path, what, error):
    """The parsed file; `error(message)` is raised naming `path` and `what` it should be."""
    try:
        with open(path, "r", encoding="utf-8") as handle:
            return json.load(handle)
    except FileNotFoundError:
        raise error(f"{path}: {what} not found") from None
    except (OSError, ValueError) as exc:
        raise error(f"{path}: not a readable JSON {what} ({exc})") from None

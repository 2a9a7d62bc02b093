import jax

jax.config.update("jax_enable_x64", True)


def edited_config(base: dict, **changes) -> dict:
    """A deep copy of a sectioned config dict with ``section__key=value`` changes (None deletes)."""
    import copy

    doc = copy.deepcopy(base)
    for dotted, value in changes.items():
        section, key = dotted.split("__")
        if value is None:
            doc[section].pop(key, None)
        else:
            doc[section][key] = value
    return doc

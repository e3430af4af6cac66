"""Light and shadow linking: a linking collection as a :class:`LinkSet`."""

from __future__ import annotations

from typing import Any

from lightspeed.compiler.scene import LinkSet


def link_set(collection: Any) -> LinkSet | None:
    """A light/shadow linking collection, child collections flattened (None: no set)."""
    if collection is None:
        return None
    ls = LinkSet(collection=collection.name)

    def add(name: str, state: str) -> None:
        target = ls.include if state == "INCLUDE" else ls.exclude
        if name not in target:
            target.append(name)

    for ob, co in zip(collection.objects, collection.collection_objects):
        add(ob.name, co.light_linking.link_state)
    for child, cc in zip(collection.children, collection.collection_children):
        state = cc.light_linking.link_state
        for ob in child.all_objects:
            add(ob.name, state)
    return ls

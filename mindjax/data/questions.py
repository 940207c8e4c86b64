"""The four EQA question types, drawn from a house's ground truth.

    location     what room is the <OBJ> located in?           referent unique in the house
    color        what color is the <OBJ>?                     referent unique in the house
    color_room   what color is the <OBJ> in the <ROOM>?       referent unique in its room
    preposition  what is <REL> the <OBJ> in the <ROOM>?       reference unique in its room and
                                                              exactly one object stands in REL to it

Rooms of a house have distinct types, so "the <ROOM>" always names one room.
"""

from __future__ import annotations

import dataclasses
from collections import Counter

from mindjax.scenes.house import House

QUESTION_TYPES = ("location", "color", "color_room", "preposition")
REL_TEXT = {"on": "on", "above": "above", "below": "below", "next_to": "next to"}


def _name(s: str) -> str:
    return s.replace("_", " ")


@dataclasses.dataclass(frozen=True)
class Question:
    type: str
    text: str
    answer: str  # an ANSWER_VOCAB token: a room type, colour or object kind
    referent: int  # object index the question is about (for preposition: the reference)
    subject: int  # preposition: the object that is the answer; -1 otherwise
    room: int  # room index named by (or holding) the referent

    @property
    def type_id(self) -> int:
        return QUESTION_TYPES.index(self.type)

    @property
    def targets(self) -> tuple[int, ...]:
        """Objects that must be visible from the target viewpoint."""
        return (self.referent,) if self.subject < 0 else (self.referent, self.subject)


def generate_questions(house: House) -> list[Question]:
    """Every unambiguous question of the four types about `house`, in a fixed order."""
    objs = house.objects
    in_house = Counter(o.kind for o in objs)
    in_room = Counter((o.room, o.kind) for o in objs)
    out: list[Question] = []
    for o in objs:
        room = house.rooms[o.room].type
        if in_house[o.kind] == 1:
            out.append(Question("location", f"what room is the {_name(o.kind)} located in?", room, o.index, -1, o.room))
    for o in objs:
        if in_house[o.kind] == 1:
            out.append(Question("color", f"what color is the {_name(o.kind)}?", o.color, o.index, -1, o.room))
    for o in objs:
        if in_room[(o.room, o.kind)] == 1:
            room = house.rooms[o.room].type
            out.append(Question("color_room", f"what color is the {_name(o.kind)} in the {_name(room)}?",
                                o.color, o.index, -1, o.room))
    subjects: dict[tuple[str, int], list[int]] = {}
    for s, rel, ref in house.relations:
        subjects.setdefault((rel, ref), []).append(s)
    for (rel, ref), subs in sorted(subjects.items(), key=lambda kv: (kv[0][1], kv[0][0])):
        r = objs[ref]
        if in_room[(r.room, r.kind)] != 1 or len(subs) != 1:
            continue
        s = objs[subs[0]]
        room = house.rooms[r.room].type
        out.append(Question("preposition", f"what is {REL_TEXT[rel]} the {_name(r.kind)} in the {_name(room)}?",
                            s.kind, r.index, s.index, r.room))
    return out


def answer_from_ground_truth(house: House, qtype: str, text: str) -> str | None:
    """Answer a question's text by reading the house directly (an independent check of
    `generate_questions`); None if the question is ambiguous or names nothing in the house."""
    kinds = {_name(o.kind): o.kind for o in house.objects}
    rooms = {_name(r.type): r for r in house.rooms}
    t = text.rstrip("?")
    if qtype in ("location", "color"):
        head = "what room is the " if qtype == "location" else "what color is the "
        kind_text = t[len(head):].removesuffix(" located in") if qtype == "location" else t[len(head):]
        matches = [o for o in house.objects if _name(o.kind) == kind_text]
        if len(matches) != 1:
            return None
        return house.rooms[matches[0].room].type if qtype == "location" else matches[0].color
    kind_text, room_text = t.rsplit(" in the ", 1)
    if room_text not in rooms:
        return None
    room = rooms[room_text]
    if qtype == "color_room":
        kind_text = kind_text[len("what color is the "):]
        matches = [o for o in house.objects if o.room == room.index and _name(o.kind) == kind_text]
        return matches[0].color if len(matches) == 1 else None
    rest = kind_text[len("what is "):]
    for rel, rt in REL_TEXT.items():
        if rest.startswith(rt + " the "):
            kind_text = rest[len(rt + " the "):]
            break
    else:
        return None
    if kind_text not in kinds:
        return None
    refs = [o for o in house.objects if o.room == room.index and _name(o.kind) == kind_text]
    if len(refs) != 1:
        return None
    subs = [s for s, r_, ref in house.relations if r_ == rel and ref == refs[0].index]
    return house.objects[subs[0]].kind if len(subs) == 1 else None

"""Task-relevant entities: which objects of a task description become object slots.

Three sources, all returning lowercase names in order of first mention:

- `extract_entities`: the built-in extractor, deterministic rules over the task text (no model).
- `LLMEntityExtractor`: the paper's method, an instruction-tuned LLM asked
  `Imagine you are a robot performing the task "<task>", what are the task-relevant objects?`,
  whose free-text answer `parse_entity_list` turns into names.
- names given by the user (`--objects "a,b"`), handled by the caller.

`dataset_entities` fixes the dataset-level slot order: slot i is the same entity in every episode, and an
entity a task does not involve is an invalid slot for that task's frames.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable

import numpy as np

# ---------------------------------------------------------------------------------------------------------
# Rule-based extractor
# ---------------------------------------------------------------------------------------------------------
# Robot task strings are short imperatives ("pick up the red block and place it in the blue bowl"), so a
# chunker that cuts the token stream at function words and verbs recovers the object noun phrases with their
# modifiers. A tagger would add a dependency for little gain on this register.

_DETERMINERS = frozenset(
    "the a an this that these those its their your my his her our some any each every all both either "
    "other another one two three four five six seven eight nine ten".split()
)
_PRONOUNS = frozenset(
    "it them they itself themselves you yourself me us something everything anything which who whom "
    "what where there here anywhere somewhere everywhere nowhere".split()
)
_PREPOSITIONS = frozenset(
    "in into on onto to towards toward from with without at by of off out over under underneath beneath "
    "above below behind beside besides between among near inside outside within through across along around "
    "against upon up down for like until before after about past via next away apart than".split()
)
# "then" and "while" split clauses just like "and".
_CONJUNCTIONS = frozenset("and or then but while so as if when nor plus".split())
_AUXILIARIES = frozenset(
    "is are be been being was were am has have had do does did will would should must may might could "
    "shall not no".split()
)  # "can" is deliberately absent: it is an object ("coke can") far more often than a modal in task text.
_ADVERBS = frozenset(
    "please now gently carefully slowly quickly fully completely partially halfway slightly again first "
    "finally also just only too very together firmly tightly securely properly".split()
)
# Directions and places: modifiers inside a noun phrase ("top drawer", "right arm") but never an object by
# themselves ("to the left", "bottom left corner", "on top of", "put it back").
_DIRECTIONS = frozenset(
    "left right up down top bottom front back middle center centre side forward forwards backward backwards "
    "upward upwards downward downwards upright sideways clockwise counterclockwise anticlockwise "
    "counter-clockwise anti-clockwise rear".split()
)
_PLACES = frozenset("corner edge end area region spot position location direction way half rest".split())
_COLOURS = frozenset(
    "red green blue yellow orange purple pink black white grey gray brown silver gold golden beige "
    "cyan magenta violet maroon navy".split()
)
# Imperative verbs of manipulation tasks (base forms; -s/-ing/-ed forms are recognised by `_verb_stem`).
_VERBS = frozenset(
    "pick place put set move push pull open close shut turn rotate twist flip slide lift raise lower drop "
    "grab grasp grip take bring carry transfer insert remove stack unstack fold unfold wipe clean sweep pour "
    "fill empty press hit knock tip topple stand hang hold reach go approach touch poke point throw toss "
    "roll spin screw unscrew plug unplug switch flick toggle cover uncover wrap unwrap stir scoop cut hand "
    "give get fetch find locate align arrange sort separate gather collect lay leave keep make use try let "
    "start stop shake squeeze pinch rearrange relocate return deliver load unload hook unhook attach detach "
    "connect disconnect tie untie straighten tilt nudge drag draw write erase peel serve cook heat boil pack "
    "unpack stow hide store organize organise tidy clear dump wash dry rinse spread stretch cap uncap seal "
    "unseal".split()
)
# Compound nouns whose modifier is also a verb and that open a task name on their own (Franka Kitchen's
# "slide cabinet"); everywhere else the context rule in `_is_verb_use` tells the two uses apart.
_COMPOUNDS = frozenset({("slide", "cabinet")})

_TOKEN = re.compile(r"[a-z0-9]+(?:[-'][a-z0-9]+)*|[,.;:!?]")
_CLAUSE_PUNCT = frozenset(",.;:!?")


def _verb_stem(word: str) -> str | None:
    """The base form if `word` is an inflection of a known verb ("picks", "placing", "stacked")."""
    if word in _VERBS:
        return word
    candidates = []
    if word.endswith("s"):
        candidates += [word[:-1], word[:-2]]  # picks, pushes
    for suffix in ("ing", "ed"):
        if word.endswith(suffix):
            stem = word[: -len(suffix)]
            candidates += [stem, stem + "e", stem[:-1]]  # picking, placing, dropping / stacked, placed
    return next((c for c in candidates if c in _VERBS), None)


def _is_function_word(word: str) -> bool:
    return (
        word in _DETERMINERS
        or word in _PRONOUNS
        or word in _PREPOSITIONS
        or word in _CONJUNCTIONS
        or word in _AUXILIARIES
        or word in _ADVERBS
        or word in _CLAUSE_PUNCT
        or word.isdigit()
    )


def _is_verb_use(prev: str | None, prev_was_verb: bool, nxt: str | None) -> bool:
    """Whether a verb-like word acts as a verb here, or as a noun or modifier ("the slide cabinet").

    A verb opens a clause (after nothing, a conjunction, punctuation, an adverb or an infinitive "to") or
    takes a determiner or pronoun as its object ("... cup place it"). After a determiner, a noun or a
    preposition it is part of a noun phrase ("the light switch", "on the empty plate"); after another verb
    it is a modifier when a noun follows ("open sliding door") and a verb otherwise ("go pick up the cup").
    """
    if nxt is not None and (nxt in _DETERMINERS or nxt in _PRONOUNS):
        return True
    if prev is None or prev in _CONJUNCTIONS or prev in _CLAUSE_PUNCT or prev in _ADVERBS or prev == "to":
        return True
    if prev_was_verb:
        return nxt is None or _is_function_word(nxt)
    return False


def _chunks(tokens: list[str]) -> list[list[str]]:
    """Maximal runs of content words: candidate noun phrases, verbs and function words removed."""
    forced = set()
    for i in range(len(tokens) - 1):
        if (tokens[i], tokens[i + 1]) in _COMPOUNDS:
            forced.update((i, i + 1))

    chunks: list[list[str]] = []
    current: list[str] = []
    prev_was_verb = False
    for i, word in enumerate(tokens):
        prev = tokens[i - 1] if i > 0 else None
        nxt = tokens[i + 1] if i + 1 < len(tokens) else None
        is_verb = (
            i not in forced
            and _verb_stem(word) is not None
            and _is_verb_use(prev, prev_was_verb, nxt)
        )
        # "yellow and white mug": a conjunction between colours joins them into one modifier.
        joins_colours = (
            word in ("and", "or")
            and current
            and all(w in _COLOURS or w in ("and", "or") for w in current)
            and nxt in _COLOURS
        )
        if joins_colours or not (is_verb or _is_function_word(word)):
            current.append(word)
        elif current:
            chunks.append(current)
            current = []
        prev_was_verb = is_verb
    if current:
        chunks.append(current)
    return chunks


def extract_entities(task: str) -> list[str]:
    """Task-relevant object names in a task description, by rules (deterministic, no model).

    Noun phrases keep their modifiers (colours, sizes, positions: "top drawer", "t-shaped block"); verbs,
    articles, prepositions, pronouns and bare directions or places ("to the left", "bottom left corner")
    are dropped. Returns lowercase names in order of first mention, without duplicates.

    >>> extract_entities("Pick up the red block and place it in the blue bowl")
    ['red block', 'blue bowl']
    """
    names: list[str] = []
    for chunk in _chunks(_TOKEN.findall(task.lower())):
        # A trailing direction or place is not the head noun ("the cup back", "bottom left corner").
        while chunk and (chunk[-1] in _DIRECTIONS or chunk[-1] in _PLACES):
            chunk = chunk[:-1]
        if chunk:
            name = " ".join(chunk)
            if name not in names:
                names.append(name)
    return names


# ---------------------------------------------------------------------------------------------------------
# LLM extractor (the paper's method)
# ---------------------------------------------------------------------------------------------------------

PROMPT = 'Imagine you are a robot performing the task "{task}", what are the task-relevant objects?'

_LIST_ITEM = re.compile(r"^\s*(?:\d+\s*[.):]|[-*+\u2022\u2013])\s+(.*)$")
_INLINE_NUMBER = re.compile(r"\s+(?=\d+[.)]\s)")  # "1. eggplant 2. pot": a new item starts at "2."
# The word after which prose names the objects: "The task-relevant objects are: ...", "... include ...".
_ANSWER_CUE = re.compile(r"\b(?:are|is|include|includes|would be|will be)\b\s*:?|:")
# Where an item's explanation starts: "Eggplant - the object to pick", "pot (the container)".
_EXPLANATION = re.compile(
    r"\s*(?:[,:(\[]|\s[-\u2013\u2014]\s|\bwhich\b|\bthat\b|\bto be\b|\bwhere\b|\bbecause\b|\bsince\b"
    r"|\bused\b|\bas the\b|\bfor the\b)"
)
_LEADING_ARTICLE = re.compile(r"^(?:the|a|an|some|both|its|their)\s+")
_MAX_NAME_WORDS = 6  # longer fragments are prose the parser failed to cut, not names


def _clean_name(item: str) -> str:
    item = re.sub(r"[*_`\"\u201c\u201d]", "", item)  # markdown emphasis and quotes
    item = _EXPLANATION.split(item, maxsplit=1)[0]
    item = re.sub(r"\s+", " ", item.strip().strip(".!?;,'").strip().lower())
    return _LEADING_ARTICLE.sub("", item)


def _prose_items(text: str) -> list[str]:
    """The comma/"and" list after the cue that follows the first "object(s)", to the end of its sentence."""
    mention = re.search(r"\bobjects?\b", text, re.I)
    start = mention.end() if mention else 0
    cue = _ANSWER_CUE.search(text, start)
    answer = text[cue.end():] if cue else text[start:] if mention else text
    answer = re.split(r"\.(?:\s|$)|\n", answer.strip(), maxsplit=1)[0]
    return re.split(r",|;|&|\band\b|\bor\b", answer)


def parse_entity_list(text: str) -> list[str]:
    """Object names in an LLM's free-text answer.

    Handles numbered and bulleted lists (one name per item, explanations after ":", " - " or "(" cut off)
    and prose such as "The task-relevant objects are: a, b and c." (the list after the cue, up to the end
    of the sentence, split at commas, "and", "or"). Markdown emphasis and quotes are removed; names are
    lowercase, without leading articles, deduplicated in order.
    """
    lines = _INLINE_NUMBER.sub("\n", text).splitlines()
    items = [m.group(1) for line in lines if (m := _LIST_ITEM.match(line))]
    names: list[str] = []
    for item in items or _prose_items(text):
        name = _clean_name(item)
        if name and len(name.split()) <= _MAX_NAME_WORDS and name not in names:
            names.append(name)
    return names


class TransformersGenerator:
    """Greedy text generation with a transformers causal LM: prompt in, the new text out."""

    def __init__(self, model, tokenizer, device: str = "cpu", max_new_tokens: int = 64):
        self.model = model
        self.tokenizer = tokenizer
        self.device = device
        self.max_new_tokens = max_new_tokens

    def encode(self, prompt: str):
        """Token ids of the prompt, as a single user turn when the tokenizer has a chat template."""
        if getattr(self.tokenizer, "chat_template", None):
            return self.tokenizer.apply_chat_template(
                [{"role": "user", "content": prompt}],
                add_generation_prompt=True,
                return_tensors="pt",
                return_dict=True,
            )["input_ids"]
        return self.tokenizer(prompt, return_tensors="pt")["input_ids"]

    def __call__(self, prompt: str) -> str:
        import torch

        input_ids = self.encode(prompt).to(self.device)  # (1, L)
        pad_id = self.tokenizer.pad_token_id
        if pad_id is None:
            pad_id = self.tokenizer.eos_token_id
        with torch.no_grad():
            output = self.model.generate(
                input_ids,
                attention_mask=torch.ones_like(input_ids),
                do_sample=False,
                max_new_tokens=self.max_new_tokens,
                pad_token_id=pad_id,
            )  # (1, L + new)
        return self.tokenizer.decode(output[0, input_ids.shape[1]:], skip_special_tokens=True)


class LLMEntityExtractor:
    """The paper's entity extractor: ask an instruction-tuned LLM, parse its answer into names.

    `generate` maps a prompt to the model's answer text; `from_pretrained` builds it from a transformers
    checkpoint, and tests pass a function returning canned answers.
    """

    def __init__(self, generate: Callable[[str], str]):
        self.generate = generate

    @classmethod
    def from_pretrained(
        cls, model_id_or_path: str, device: str = "cpu", max_new_tokens: int = 64
    ) -> LLMEntityExtractor:
        from transformers import AutoModelForCausalLM, AutoTokenizer

        from .models import hf_from_pretrained

        tokenizer = hf_from_pretrained(AutoTokenizer, model_id_or_path, "entity model tokenizer")
        model = hf_from_pretrained(AutoModelForCausalLM, model_id_or_path, "entity model").to(device).eval()
        return cls(TransformersGenerator(model, tokenizer, device, max_new_tokens))

    def __call__(self, task: str) -> list[str]:
        return parse_entity_list(self.generate(PROMPT.format(task=task)))


# ---------------------------------------------------------------------------------------------------------
# Dataset-level slot order
# ---------------------------------------------------------------------------------------------------------


def dataset_entities(
    tasks: Iterable[str], extract: Callable[[str], list[str]]
) -> tuple[list[str], dict[str, list[str]]]:
    """The dataset's entity list and, per distinct task, the entities it involves.

    The list is in order of first appearance over `tasks` in the given order (pass them in episode order
    so the slot order is reproducible); `extract` runs once per distinct task.
    """
    entities: list[str] = []
    per_task: dict[str, list[str]] = {}
    for task in tasks:
        if task in per_task:
            continue
        per_task[task] = extract(task)
        for name in per_task[task]:
            if name not in entities:
                entities.append(name)
    return entities, per_task


def slot_validity(entities: list[str], involved: list[str]) -> np.ndarray:
    """Which dataset-level object slots a task's frames may fill: (K,) bool, False for uninvolved ones."""
    return np.array([name in involved for name in entities], dtype=bool)  # (K,)

"""Task-relevant entities: which objects of a task description become object slots.

Three sources, all returning lowercase names in order of first mention:

- `extract_entities`: the built-in extractor, deterministic rules over the task text (no model).
- `LLMEntityExtractor`: the paper's method, an instruction-tuned LLM asked
  `Imagine you are a robot performing the task "<task>", what are the task-relevant objects?`
  (followed by a request for a comma-separated list, see `PROMPT`), whose free-text answer
  `parse_entity_list` turns into names.
- names given by the user (`--objects "a,b"`), handled by the caller.

`dataset_entities` fixes the dataset-level slot order: slot i is the same entity in every episode, and an
entity a task does not involve is an invalid slot for that task's frames.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable
from dataclasses import dataclass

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

# The paper's question, verbatim, opens the prompt. The sentence after it is not in the paper: asked the
# question alone, chat models answer with headings, tables and a paragraph per object, which spends the token
# budget on text that holds no names and gives the parser more to misread; asked for a list, they name the
# objects and stop.
QUESTION = 'Imagine you are a robot performing the task "{task}", what are the task-relevant objects?'
PROMPT = QUESTION + " Answer with a comma-separated list of the object names only."

# Room for an answer that ignores the requested format: a numbered list with a sentence per object takes
# 30-40 tokens an object. An answer that still reaches the limit loses only its unfinished last item.
MAX_NEW_TOKENS = 384

_LIST_ITEM = re.compile(r"^(\s*)(?:\d+\s*[.):]|[-*+\u2022\u2013])\s+(.*)$")
_INLINE_NUMBER = re.compile(r"\s+(?=\d+[.)]\s)")  # "1. eggplant 2. pot": a new item starts at "2."
_HEADING = re.compile(r"^\s*#")
_BOLD_LINE = re.compile(r"^\s*\*\*[^*]+\*\*:?\s*$")  # "**Objects to manipulate:**" on a line of its own
_TABLE_ROW = re.compile(r"^\s*\|")
_TABLE_SEPARATOR = re.compile(r"^[\s|:-]+$")  # |---|:---:|
_NAME_COLUMN = re.compile(r"\b(?:objects?|names?|items?|entity|entities)\b", re.I)
# The word after which prose names the objects: "The task-relevant objects are: ...", "... include ...".
_ANSWER_CUE = re.compile(r"\b(?:are|is|include|includes|would be|will be)\b\s*:?|:")
# Where an item's explanation starts: "Eggplant - the object to pick", "pot (the container)".
_EXPLANATION = re.compile(
    r"\s*(?:[,:(\[]|\s[-\u2013\u2014]\s|\bwhich\b|\bthat\b|\bto be\b|\bwhere\b|\bbecause\b|\bsince\b"
    r"|\bused\b|\bas the\b|\bfor the\b)"
)
# Markdown emphasis (**x**, *x*, `x`, _x_) and quotes; an underscore inside a word ("coke_can") stays.
_EMPHASIS = re.compile(r"[*`\"\u201c\u201d]|(?<!\w)_+|_+(?!\w)")
# Where a name can end: a name that runs to the end of a cut answer may be unfinished ("blue bo").
_ITEM_BOUNDARY = re.compile(r"[\n,;:]|[.!?](?=\s)")
_LEADING_ARTICLE = re.compile(r"^(?:the|a|an|some|both|its|their)\s+")
_MAX_NAME_WORDS = 6  # longer fragments are prose the parser failed to cut, not names


def _clean_name(item: str) -> str:
    item = _EXPLANATION.split(_EMPHASIS.sub("", item), maxsplit=1)[0]
    item = re.sub(r"\s+", " ", item.strip().strip(".!?;,'").strip().lower())
    return _LEADING_ARTICLE.sub("", item)


def _without_thinking(text: str) -> str:
    """The answer after a reasoning block: "<think>...</think>" (only its end where the chat template opens
    it in the prompt); an unclosed block was cut at the token limit and holds no answer."""
    return text.rsplit("</think>", 1)[-1].split("<think>", 1)[0]


def _finished_part(text: str) -> str:
    """A cut answer up to its last name boundary: the text after it stopped mid-name ("blue bo")."""
    ends = [m.end() for m in _ITEM_BOUNDARY.finditer(text)]
    return text[: ends[-1]] if ends else ""


def _is_label(item: str) -> bool:
    """A list item written like a group label ("1. **Objects to manipulate:**")."""
    return _EMPHASIS.sub("", item).rstrip().endswith(":")


def _table_cells(row: str) -> list[str]:
    return [cell.strip() for cell in row.strip().strip("|").split("|")]


def _name_column(header: list[str]) -> int:
    """The table column headed like names ("Object", "Item"), else the first."""
    return next((i for i, cell in enumerate(header) if _NAME_COLUMN.search(cell)), 0)


def _entries(lines: list[str]) -> list[tuple[int, str]]:
    """(indent, text) of each list item and of the names cell of each table body row, in order."""
    entries: list[tuple[int, str]] = []
    header: list[str] = []
    column = None  # the names column while in a table's body
    for line in lines:
        if _TABLE_ROW.match(line):
            if _TABLE_SEPARATOR.match(line):
                column = _name_column(header)
            elif column is None:
                header = _table_cells(line)
            elif column < len(cells := _table_cells(line)):
                entries.append((0, cells[column]))
            continue
        column = None
        if m := _LIST_ITEM.match(line):
            entries.append((len(m.group(1)), m.group(2)))
    return entries


def _structured_items(lines: list[str]) -> list[str]:
    """The items of the answer's lists and the names column of its tables.

    An item that labels the sub-items under it ("Objects to manipulate:") is left out and they are names;
    the sub-items of a name are its details ("Role: the object to pick") and are left out. A label-like item
    without sub-items ("1. **Red block:**" and a paragraph under it) is a name.
    """
    entries = _entries(lines)
    items: list[str] = []
    parents: list[tuple[int, bool]] = []  # (indent, whether its sub-items are names) of the enclosing items
    for i, (indent, item) in enumerate(entries):
        while parents and parents[-1][0] >= indent:
            parents.pop()
        among_names = not parents or parents[-1][1]
        label = _is_label(item) and i + 1 < len(entries) and entries[i + 1][0] > indent
        if among_names and not label:
            items.append(item)
        parents.append((indent, among_names and label))
    return items


def _is_lead_in(line: str) -> bool:
    """A line that frames the answer rather than giving it: a markdown or bold heading, a table row, or a
    lead-in ("Here are the objects:", "Sure!")."""
    plain = _EMPHASIS.sub("", line).rstrip()
    return bool(
        _HEADING.match(line) or _BOLD_LINE.match(line) or _TABLE_ROW.match(line) or plain.endswith((":", "!"))
    )


def _prose_items(lines: list[str]) -> list[str]:
    """The comma/"and" list after the cue that follows the first "object(s)", to the end of its sentence;
    without such a cue, the first line's. Headings, table rows and lead-in lines are no part of it."""
    text = "\n".join(line for line in lines if not _is_lead_in(line))
    mention = re.search(r"\bobjects?\b", text, re.I)
    start = mention.end() if mention else 0
    cue = _ANSWER_CUE.search(text, start)
    answer = text[cue.end():] if cue else text[start:] if mention else text
    answer = re.split(r"\.(?:\s|$)|\n", answer.strip(), maxsplit=1)[0]
    return re.split(r",|;|&|\band\b|\bor\b", answer)


def parse_entity_list(text: str, truncated: bool = False) -> list[str]:
    """Object names in an LLM's free-text answer.

    Handles numbered and bulleted lists (one name per item, explanations after ":", " - " or "(" cut off;
    group labels and per-name details in sub-lists left out), markdown tables (the column headed "object",
    "name" or "item", else the first), and prose such as "The task-relevant objects are: a, b and c." or a
    comma-separated line (the list after the cue, up to the end of the sentence, split at commas, "and",
    "or"). Reasoning in <think> blocks, markdown headings, bold heading lines and lead-ins ("Sure!") are
    skipped. `truncated`: generation stopped at its token limit, so the name the text ends in may be cut
    short and is dropped. Names are lowercase, without emphasis, quotes or leading articles, deduplicated
    in order.
    """
    if truncated:
        text = _finished_part(text)
    lines = _INLINE_NUMBER.sub("\n", _without_thinking(text)).splitlines()
    names: list[str] = []
    for item in _structured_items(lines) or _prose_items(lines):
        name = _clean_name(item)
        if re.search(r"[a-z]", name) and len(name.split()) <= _MAX_NAME_WORDS and name not in names:
            names.append(name)
    return names


@dataclass(frozen=True)
class Answer:
    """What a model generated for a prompt."""

    text: str
    truncated: bool = False
    """Generation stopped at its token limit instead of ending the answer."""


class TransformersGenerator:
    """Greedy text generation with a transformers causal LM: prompt in, the new text out."""

    def __init__(self, model, tokenizer, device: str = "cpu", max_new_tokens: int = MAX_NEW_TOKENS):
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
                # Thinking templates (Qwen3's) otherwise spend the token budget on reasoning before the
                # answer; a template that does not read the variable ignores it.
                enable_thinking=False,
                return_tensors="pt",
                return_dict=True,
            )["input_ids"]
        return self.tokenizer(prompt, return_tensors="pt")["input_ids"]

    def _end_ids(self) -> set[int]:
        """Tokens that end an answer: the generation config may list several (a chat model's end of turn
        besides its end of text), the tokenizer names one."""
        configured = self.model.generation_config.eos_token_id
        ids = set(configured) if isinstance(configured, list) else {configured}
        return (ids | {self.tokenizer.eos_token_id}) - {None}

    def __call__(self, prompt: str) -> Answer:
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
        new = output[0, input_ids.shape[1]:].tolist()
        # At the limit the answer was cut, unless the limit fell on the token that ends it.
        truncated = len(new) >= self.max_new_tokens and new[-1] not in self._end_ids()
        return Answer(self.tokenizer.decode(new, skip_special_tokens=True), truncated)


class LLMEntityExtractor:
    """The paper's entity extractor: ask an instruction-tuned LLM, parse its answer into names.

    `generate` maps a prompt to the model's `Answer`; `from_pretrained` builds it from a transformers
    checkpoint, and tests pass a function returning canned answers.
    """

    def __init__(self, generate: Callable[[str], Answer]):
        self.generate = generate

    @classmethod
    def from_pretrained(
        cls, model_id_or_path: str, device: str = "cpu", max_new_tokens: int = MAX_NEW_TOKENS,
        trust_remote_code: bool = False,
    ) -> LLMEntityExtractor:
        """trust_remote_code: let the checkpoint run its own modelling code (transformers' option)."""
        from transformers import AutoModelForCausalLM, AutoTokenizer

        from .models import hf_from_pretrained  # with transformers above: only an LLM extractor loads them

        tokenizer = hf_from_pretrained(
            AutoTokenizer, model_id_or_path, "entity model tokenizer", trust_remote_code=trust_remote_code
        )
        model = hf_from_pretrained(
            AutoModelForCausalLM, model_id_or_path, "entity model", trust_remote_code=trust_remote_code
        )
        return cls(TransformersGenerator(model.to(device).eval(), tokenizer, device, max_new_tokens))

    def __call__(self, task: str) -> list[str]:
        answer = self.generate(PROMPT.format(task=task))
        return parse_entity_list(answer.text, truncated=answer.truncated)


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

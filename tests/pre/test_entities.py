"""Entity extraction: the rule-based extractor on real-style task strings, LLM answer parsing, slot order."""

import pytest
import torch

from hodor_pre import models
from hodor_pre.precompute_config import PrecomputeConfig
from hodor_pre.entities import (
    PROMPT,
    Answer,
    LLMEntityExtractor,
    TransformersGenerator,
    dataset_entities,
    extract_entities,
    parse_entity_list,
    slot_validity,
)
from hodor_pre.pipeline import make_extractor
from hodor_schemas import HodorError

# (task, expected entities in order of first mention). Phrasing taken from LeRobot (pusht, aloha, koch,
# so100), Open X-Embodiment (RT-1 / fractal), Bridge, LIBERO, Language Table and Franka Kitchen.
TASKS = [
    ("Push the T-shaped block onto the T-shaped target.", ["t-shaped block", "t-shaped target"]),
    ("Insert the peg into the socket.", ["peg", "socket"]),
    ("Pick up the cube with the right arm and transfer it to the left arm.",
     ["cube", "right arm", "left arm"]),
    ("Pick up the red block and place it in the blue bowl", ["red block", "blue bowl"]),
    ("Grasp the orange towel and fold it", ["orange towel"]),
    ("Grasp a lego block and put it in the bin.", ["lego block", "bin"]),
    ("Pick the yellow cube and place it in the white plate", ["yellow cube", "white plate"]),
    ("Put the tape in the box", ["tape", "box"]),
    ("Pick up the screwdriver and put it in the container", ["screwdriver", "container"]),
    ("pick coke can", ["coke can"]),
    ("move blue chip bag near sponge", ["blue chip bag", "sponge"]),
    ("place water bottle into middle drawer", ["water bottle", "middle drawer"]),
    ("knock redbull can over", ["redbull can"]),
    ("pick rxbar chocolate from bottom drawer and place on counter",
     ["rxbar chocolate", "bottom drawer", "counter"]),
    ("open top drawer", ["top drawer"]),
    ("move 7up can near apple", ["7up can", "apple"]),
    ("pick green rice chip bag from top drawer", ["green rice chip bag", "top drawer"]),
    ("place 7up can upright", ["7up can"]),
    ("open right fridge door", ["right fridge door"]),
    ("close the fridge door", ["fridge door"]),
    ("put eggplant in pot", ["eggplant", "pot"]),
    ("put carrot on plate", ["carrot", "plate"]),
    ("put the spoon on the towel", ["spoon", "towel"]),
    ("take broccoli out of pan", ["broccoli", "pan"]),
    ("put small spoon from basket to tray", ["small spoon", "basket", "tray"]),
    ("flip pot upright which is in sink", ["pot", "sink"]),
    ("open the microwave", ["microwave"]),
    ("move the yellow and white sponge to the left side of the stove", ["yellow and white sponge", "stove"]),
    ("fold the cloth from top right to bottom left", ["cloth"]),
    ("put the knife on the cutting board", ["knife", "cutting board"]),
    ("put lid on pot or pan", ["lid", "pot", "pan"]),
    ("move the silver pot to the bottom right of the stove", ["silver pot", "stove"]),
    ("put detergent from sink into drying rack", ["detergent", "sink", "drying rack"]),
    ("turn faucet front to left", ["faucet"]),
    ("close the brown box flap", ["brown box flap"]),
    ("put cup from anywhere into sink", ["cup", "sink"]),
    ("put the pink stuffed animal on the towel", ["pink stuffed animal", "towel"]),
    ("slide cabinet", ["slide cabinet"]),
    ("open the slide cabinet", ["slide cabinet"]),
    ("hinge cabinet", ["hinge cabinet"]),
    ("bottom burner", ["bottom burner"]),
    ("turn on the light switch", ["light switch"]),
    ("move the kettle to the top left burner", ["kettle", "top left burner"]),
    ("pick up the black bowl between the plate and the ramekin and place it on the plate",
     ["black bowl", "plate", "ramekin"]),
    ("open the top drawer and put the bowl inside", ["top drawer", "bowl"]),
    ("put both the alphabet soup and the tomato sauce in the basket",
     ["alphabet soup", "tomato sauce", "basket"]),
    ("turn on the stove and put the moka pot on it", ["stove", "moka pot"]),
    ("put the wine bottle on top of the cabinet", ["wine bottle", "cabinet"]),
    ("push the plate to the front of the stove", ["plate", "stove"]),
    ("pick up the book and place it in the back compartment of the caddy",
     ["book", "back compartment", "caddy"]),
    ("put the white mug on the left plate and put the yellow and white mug on the right plate",
     ["white mug", "left plate", "yellow and white mug", "right plate"]),
    ("put the black bowl in the bottom drawer of the cabinet and close it",
     ["black bowl", "bottom drawer", "cabinet"]),
    ("put the yellow and white mug in the microwave and close it", ["yellow and white mug", "microwave"]),
    ("pick up the salad dressing and place it in the basket", ["salad dressing", "basket"]),
    ("put the frying pan on the stove", ["frying pan", "stove"]),
    ("turn off the stove", ["stove"]),
    ("push the blue cube to the bottom left corner", ["blue cube"]),
    ("slide the red star next to the green circle", ["red star", "green circle"]),
    ("push the green circle towards the yellow heart", ["green circle", "yellow heart"]),
    ("place the green cube on top of the yellow cube", ["green cube", "yellow cube"]),
    ("stack the cups", ["cups"]),
    ("insert the peg into the hole", ["peg", "hole"]),
    ("knock the can over", ["can"]),
    ("turn the faucet", ["faucet"]),
    ("wipe the table with the sponge", ["table", "sponge"]),
    ("rotate the valve clockwise", ["valve"]),
    ("Put the cup to the left of the plate.", ["cup", "plate"]),
    ("put the cup back in the sink", ["cup", "sink"]),
    ("open sliding door", ["sliding door"]),
    ("lift the lid off the pot", ["lid", "pot"]),
    ("pour the water from the cup into the bowl", ["water", "cup", "bowl"]),
    ("hang the mug on the rack", ["mug", "rack"]),
    ("press the red button", ["red button"]),
    ("sweep the beans into the dustpan using the brush", ["beans", "dustpan", "brush"]),
    ("put the marker into the pen holder", ["marker", "pen holder"]),
]


def test_extractor_precision_recall():
    true_pos = false_pos = false_neg = 0
    misses = []
    for task, expected in TASKS:
        got = extract_entities(task)
        true_pos += len(set(got) & set(expected))
        false_pos += len(set(got) - set(expected))
        false_neg += len(set(expected) - set(got))
        if got != expected:
            misses.append((task, got, expected))
    precision = true_pos / (true_pos + false_pos)
    recall = true_pos / (true_pos + false_neg)
    print(f"\nentity extractor on {len(TASKS)} tasks: precision {precision:.3f}, recall {recall:.3f}")
    for miss in misses:
        print("  task %r -> %r, expected %r" % miss)
    assert len(TASKS) >= 20
    assert precision >= 0.95 and recall >= 0.95, misses


def test_extractor_order_dedup_and_determinism():
    task = "Pick up the red block, put the red block on the plate, then push the plate."
    assert extract_entities(task) == ["red block", "plate"]
    assert extract_entities(task) == extract_entities(task)
    assert extract_entities("") == []
    assert extract_entities("move left") == []


@pytest.mark.parametrize(
    "answer, expected",
    [
        ("The task-relevant objects are: eggplant, pot.", ["eggplant", "pot"]),
        ("The task-relevant objects are: a red block, the blue bowl and the table.",
         ["red block", "blue bowl", "table"]),
        ("The task-relevant objects are:\nEggplant, pot", ["eggplant", "pot"]),
        ("The task-relevant objects would be the cup and the saucer. The table is not relevant.",
         ["cup", "saucer"]),
        ("Sure! The objects I need to interact with are the microwave door and its handle.",
         ["microwave door", "handle"]),
        ("Eggplant, pot", ["eggplant", "pot"]),
        ('"eggplant", "pot"', ["eggplant", "pot"]),
        ("1. Eggplant\n2. Pot", ["eggplant", "pot"]),
        ("1. eggplant 2. pot 3. sink", ["eggplant", "pot", "sink"]),
        ('As a robot performing the task "put eggplant in pot", the task-relevant objects are:\n\n'
         "1. **Eggplant**: the object to be picked up and moved.\n"
         "2. **Pot**: the container where the eggplant is placed.\n\n"
         "These objects are essential for completing the task.", ["eggplant", "pot"]),
        ("- red block\n- blue bowl (the target container)\n", ["red block", "blue bowl"]),
        ("* The kettle - needs to be moved\n* The top left burner", ["kettle", "top left burner"]),
        ("Task-relevant objects:\n\u2022 Coke can\n\u2022 Table", ["coke can", "table"]),
        ("1) the sponge, which is used for wiping\n2) the table\n3) The Table", ["sponge", "table"]),
        ("", []),
    ],
)
def test_parse_entity_list(answer, expected):
    assert parse_entity_list(answer) == expected


RED_BLUE = '"pick up the red block and place it in the blue bowl"'
# (answer, whether generation stopped at the token limit, expected names): answers in the styles chat models
# give to the paper's question, with and without the request for a comma-separated list.
CHAT_ANSWERS = {
    "numbered bold with explanations": (
        f"As a robot performing the task {RED_BLUE}, the task-relevant objects are:\n\n"
        "1. **Red block**: This is the object I need to grasp and lift.\n"
        "2. **Blue bowl**: This is the container where the red block must be placed.\n\n"
        "These two objects are essential for completing the task successfully.",
        False, ["red block", "blue bowl"]),
    "bold heading line and bullets": (
        "**Task-relevant objects:**\n\n"
        "- **Eggplant** \u2013 the vegetable to pick up\n"
        "- **Pot** \u2013 the container to put it in\n",
        False, ["eggplant", "pot"]),
    "markdown table": (
        "Here are the task-relevant objects for this task:\n\n"
        "| # | Object | Role |\n"
        "|---|--------|------|\n"
        "| 1 | **Red block** | The object to pick up |\n"
        "| 2 | **Blue bowl** | The target container |\n\n"
        "Both are needed to complete the task.",
        False, ["red block", "blue bowl"]),
    "headings and grouped list": (
        "### Task-relevant objects\n\n"
        "1. **Objects to manipulate:**\n"
        "   - Red block\n"
        "2. **Target locations:**\n"
        "   - Blue bowl\n\n"
        "### Why these objects\n"
        "The red block must be moved, and the blue bowl receives it.",
        False, ["red block", "blue bowl"]),
    "names with detail bullets": (
        "1. **Kettle**\n"
        "   - Role: the object to move\n"
        "   - Location: on the bottom right burner\n"
        "2. **Top left burner**\n"
        "   - Role: where the kettle goes",
        False, ["kettle", "top left burner"]),
    "bold names with a colon, explanations below": (
        "1. **Red block:**\n   The object I need to pick up.\n2. **Blue bowl:**\n   The container it goes into.",
        False, ["red block", "blue bowl"]),
    "prose sentence": (
        "The task-relevant objects are the red block and the blue bowl.", False, ["red block", "blue bowl"]),
    "comma-separated line": ("Eggplant, pot, sink", False, ["eggplant", "pot", "sink"]),
    "lead-in line, then the list": ("Sure!\n\n`red block`, `blue bowl`", False, ["red block", "blue bowl"]),
    "thinking block": (
        "<think>\nThe user wants the objects for \"put eggplant in pot\". The objects are the eggplant, the pot, "
        "and maybe the stove it stands on.\n</think>\n\nEggplant, pot",
        False, ["eggplant", "pot"]),
    "thinking opened by the template": (
        "Okay, the objects here are the cup and perhaps the table.\n</think>\n\ncup, saucer", False, ["cup", "saucer"]),
    "cut mid-item at the token limit": (
        f"As a robot performing the task {RED_BLUE}, the task-relevant objects are:\n\n"
        "1. **Red block**: The object to grasp and lift.\n"
        "2. **Blue",
        True, ["red block"]),
    "comma-separated line cut at the token limit": ("red block, blue bowl, gre", True, ["red block", "blue bowl"]),
    "thinking cut at the token limit": ("<think>\nThe task says to pick up the red block and", True, []),
}


def test_parse_entity_list_on_chat_answers():
    got = {style: parse_entity_list(answer, truncated=cut) for style, (answer, cut, _) in CHAT_ANSWERS.items()}
    assert got == {style: expected for style, (_, _, expected) in CHAT_ANSWERS.items()}


def test_llm_extractor_asks_the_paper_question_for_a_list_and_parses_the_answer():
    prompts = []

    def generate(prompt):
        prompts.append(prompt)
        return Answer("The task-relevant objects are:\n1. Eggplant - to be picked\n2. Pot - the cont", truncated=True)

    extractor = LLMEntityExtractor(generate)
    assert extractor("put eggplant in pot") == ["eggplant"]  # the item cut at the token limit is dropped
    paper = 'Imagine you are a robot performing the task "put eggplant in pot", what are the task-relevant objects?'
    assert prompts == [paper + " Answer with a comma-separated list of the object names only."]


def _tiny_chat_model(path):
    """A random 1-layer Llama and a word-level tokenizer with a chat template, saved like a hub checkpoint.

    The template opens the answer with an empty thinking block when `enable_thinking` is false, as Qwen3's does.
    """
    from tokenizers import Tokenizer, models, normalizers, pre_tokenizers
    from transformers import LlamaConfig, LlamaForCausalLM, PreTrainedTokenizerFast

    words = (
        'imagine you are a robot performing the task put eggplant in pot what - relevant objects ? " , '
        "answer with comma separated list of object names only ."
    )
    special = ["<user>", "<assistant>", "<think>", "</think>"]
    vocab = {w: i for i, w in enumerate(["[UNK]", "<eos>", *special, *words.split()])}
    assert len(set(vocab.values())) == len(vocab) == max(vocab.values()) + 1
    backend = Tokenizer(models.WordLevel(vocab, unk_token="[UNK]"))
    backend.normalizer = normalizers.Lowercase()
    backend.pre_tokenizer = pre_tokenizers.BertPreTokenizer()  # words and single punctuation marks
    tokenizer = PreTrainedTokenizerFast(
        tokenizer_object=backend, unk_token="[UNK]", eos_token="<eos>",
        additional_special_tokens=special,
    )
    tokenizer.chat_template = (
        "{% for m in messages %}<user> {{ m['content'] }}{% endfor %}"
        "{% if add_generation_prompt %} <assistant>"
        "{% if enable_thinking is defined and enable_thinking is false %} <think> </think>{% endif %}{% endif %}"
    )
    torch.manual_seed(0)
    config = LlamaConfig(
        vocab_size=len(vocab), hidden_size=16, intermediate_size=32, num_hidden_layers=1,
        num_attention_heads=2, num_key_value_heads=2, max_position_embeddings=512,
        bos_token_id=None, eos_token_id=1, pad_token_id=1,
    )
    LlamaForCausalLM(config).save_pretrained(path)
    tokenizer.save_pretrained(path)
    return tokenizer


def test_llm_extractor_from_pretrained_runs_greedy_chat_generation(tmp_path):
    # Random weights say nothing about answers; this checks loading, the chat prompt and greedy decoding.
    torch.set_num_threads(1)
    tokenizer = _tiny_chat_model(tmp_path)
    extractor = LLMEntityExtractor.from_pretrained(str(tmp_path), max_new_tokens=6)
    generator = extractor.generate
    assert isinstance(generator, TransformersGenerator)

    prompt = PROMPT.format(task="put eggplant in pot")
    ids = generator.encode(prompt)[0].tolist()
    user, assistant = tokenizer.convert_tokens_to_ids(["<user>", "<assistant>"])
    assert ids[0] == user and ids[-3] == assistant  # one user turn, then the generation prompt
    assert ids[1:-3] == tokenizer(prompt)["input_ids"]  # the exact prompt, nothing unknown
    assert tokenizer.unk_token_id not in ids

    answer = generator(prompt)
    assert isinstance(answer.text, str)
    assert len(tokenizer(answer.text)["input_ids"]) <= 6  # only the new tokens come back
    assert generator(prompt) == answer  # greedy
    assert extractor("put eggplant in pot") == parse_entity_list(answer.text, truncated=answer.truncated)

    generator.tokenizer.chat_template = None  # a base model: the prompt goes in as plain text
    assert generator.encode(prompt)[0].tolist() == tokenizer(prompt)["input_ids"]


def test_llm_generation_has_room_for_an_answer_and_thinking_is_off(tmp_path, monkeypatch):
    torch.set_num_threads(1)
    tokenizer = _tiny_chat_model(tmp_path)
    generator = LLMEntityExtractor.from_pretrained(str(tmp_path)).generate
    calls = []
    generate = generator.model.generate

    def spy(*args, **kwargs):
        calls.append(kwargs)
        return generate(*args, **kwargs)

    monkeypatch.setattr(generator.model, "generate", spy)
    prompt = PROMPT.format(task="put eggplant in pot")
    generator(prompt)
    assert calls[0]["max_new_tokens"] >= 256  # a numbered list with an explanation per object fits
    # enable_thinking=False reached the template, which then closes the thinking block before the answer.
    think, end_think = tokenizer.convert_tokens_to_ids(["<think>", "</think>"])
    assert generator.encode(prompt)[0, -2:].tolist() == [think, end_think]


def test_llm_generator_tells_an_answer_cut_at_the_token_limit(tmp_path):
    torch.set_num_threads(1)
    _tiny_chat_model(tmp_path)
    prompt = PROMPT.format(task="put eggplant in pot")
    generator = LLMEntityExtractor.from_pretrained(str(tmp_path), max_new_tokens=3).generate
    generator.model.generation_config.suppress_tokens = [generator.tokenizer.eos_token_id]
    assert generator(prompt).truncated  # no end token: generation ran out of tokens

    generator = LLMEntityExtractor.from_pretrained(str(tmp_path), max_new_tokens=1).generate
    generator.model.generation_config.eos_token_id = list(range(generator.model.config.vocab_size))
    assert not generator(prompt).truncated  # its one token, at the limit, ends the answer


def test_trust_remote_code_reaches_the_entity_model_loaders(tmp_path, monkeypatch):
    torch.set_num_threads(1)
    _tiny_chat_model(tmp_path)
    seen = []
    load = models.hf_from_pretrained

    def spy(cls, name, what, **kwargs):
        seen.append((what, kwargs))
        return load(cls, name, what, **kwargs)

    monkeypatch.setattr(models, "hf_from_pretrained", spy)
    for trust in (False, True):
        seen.clear()
        make_extractor(PrecomputeConfig(entity_model=str(tmp_path), trust_remote_code=trust))
        assert seen == [(what, {"trust_remote_code": trust}) for what in ("entity model tokenizer", "entity model")]


def test_precompute_trust_remote_code_flag(cli, monkeypatch, tmp_path):
    import hodor_pre.precompute

    configs = []

    def stop(dataset, out, cfg, **kwargs):
        configs.append(cfg)
        raise HodorError("stop here")

    monkeypatch.setattr(hodor_pre.precompute, "run_precompute", stop)
    run = ("precompute", "--dataset", tmp_path, "--out", tmp_path / "c.zarr", "--entity-model", "some-llm")
    cli(*run)
    cli(*run, "--trust-remote-code")
    assert [cfg.trust_remote_code for cfg in configs] == [False, True]


def test_dataset_entities_order_and_invalid_slots():
    tasks = ["put eggplant in pot", "put carrot on plate", "put eggplant in pot", "put the carrot in the pot"]
    calls = []

    def extract(task):
        calls.append(task)
        return extract_entities(task)

    entities, per_task = dataset_entities(tasks, extract)
    assert entities == ["eggplant", "pot", "carrot", "plate"]  # order of first appearance
    assert calls == [tasks[0], tasks[1], tasks[3]]  # once per distinct task
    assert per_task["put the carrot in the pot"] == ["carrot", "pot"]
    assert slot_validity(entities, per_task["put carrot on plate"]).tolist() == [False, False, True, True]
    involved = per_task["put the carrot in the pot"]
    assert slot_validity(entities, involved).tolist() == [False, True, True, False]

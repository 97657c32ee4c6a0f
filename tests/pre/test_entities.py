"""Entity extraction: the rule-based extractor on real-style task strings, LLM answer parsing, slot order."""

import pytest
import torch

from hodor_pre.entities import (
    PROMPT,
    LLMEntityExtractor,
    TransformersGenerator,
    dataset_entities,
    extract_entities,
    parse_entity_list,
    slot_validity,
)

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


def test_llm_extractor_sends_the_paper_prompt_and_parses_the_answer():
    prompts = []

    def generate(prompt):
        prompts.append(prompt)
        return "The task-relevant objects are:\n1. Eggplant - to be picked\n2. Pot - the container"

    extractor = LLMEntityExtractor(generate)
    assert extractor("put eggplant in pot") == ["eggplant", "pot"]
    assert prompts == [
        'Imagine you are a robot performing the task "put eggplant in pot", '
        "what are the task-relevant objects?"
    ]


def _tiny_chat_model(path):
    """A random 1-layer Llama and a word-level tokenizer with a chat template, saved like a hub checkpoint."""
    from tokenizers import Tokenizer, models, normalizers, pre_tokenizers
    from transformers import LlamaConfig, LlamaForCausalLM, PreTrainedTokenizerFast

    words = 'imagine you are a robot performing the task put eggplant in pot what - relevant objects ? " ,'
    vocab = {w: i for i, w in enumerate(["[UNK]", "<eos>", "<user>", "<assistant>", *words.split()])}
    assert len(set(vocab.values())) == len(vocab) == max(vocab.values()) + 1
    backend = Tokenizer(models.WordLevel(vocab, unk_token="[UNK]"))
    backend.normalizer = normalizers.Lowercase()
    backend.pre_tokenizer = pre_tokenizers.BertPreTokenizer()  # words and single punctuation marks
    tokenizer = PreTrainedTokenizerFast(
        tokenizer_object=backend, unk_token="[UNK]", eos_token="<eos>",
        additional_special_tokens=["<user>", "<assistant>"],
    )
    tokenizer.chat_template = (
        "{% for m in messages %}<user> {{ m['content'] }}{% endfor %}"
        "{% if add_generation_prompt %} <assistant>{% endif %}"
    )
    torch.manual_seed(0)
    config = LlamaConfig(
        vocab_size=len(vocab), hidden_size=16, intermediate_size=32, num_hidden_layers=1,
        num_attention_heads=2, num_key_value_heads=2, max_position_embeddings=64,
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
    assert ids[0] == user and ids[-1] == assistant  # one user turn, then the generation prompt
    assert ids[1:-1] == tokenizer(prompt)["input_ids"]  # the exact prompt, nothing unknown
    assert tokenizer.unk_token_id not in ids

    answer = generator(prompt)
    assert isinstance(answer, str)
    assert len(tokenizer(answer)["input_ids"]) <= 6  # only the new tokens come back
    assert generator(prompt) == answer  # greedy
    assert extractor("put eggplant in pot") == parse_entity_list(answer)

    generator.tokenizer.chat_template = None  # a base model: the prompt goes in as plain text
    assert generator.encode(prompt)[0].tolist() == tokenizer(prompt)["input_ids"]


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

"""``database.lexicon``: stems, phrases in order, head nouns, working-part phrases, task functions."""

from __future__ import annotations

import pytest

from database.lexicon import (
    FunctionWords,
    find_phrase,
    head_match,
    instrument_phrases,
    name_tokens,
    read_function,
    stem,
    tokens,
)


@pytest.mark.parametrize("forms", [("dice", "diced", "dicing", "dices"), ("stir", "stirring", "stirred", "stirs"),
                                   ("fry", "fried", "fries", "frying"), ("serve", "served", "serving", "serves"),
                                   ("scrape", "scraped", "scraping")])
def test_a_verbs_forms_share_one_stem(forms):
    assert len({stem(f) for f in forms}) == 1, {f: stem(f) for f in forms}


def test_find_phrase_allows_words_between_in_order():
    text = tokens("turn the burgers over")
    assert find_phrase(tokens("turn over"), text).length == 2
    assert find_phrase(tokens("over turn"), text) is None
    assert find_phrase(tokens("top up"), tokens("top up everyone's glasses")).position == 0


@pytest.mark.parametrize(("name", "want"), [("paring knife", ("par", "knif")), ("a pair of scissors", ("scissor",)),
                                            ("cup of tea", ("cup",)), ("knife with a wooden handle", ("knif",))])
def test_name_tokens_end_at_the_head_noun(name, want):
    assert name_tokens(name) == want


def test_head_match_needs_the_head_noun():
    assert head_match(name_tokens("knife"), name_tokens("paring knife")) == 1.0
    assert head_match(name_tokens("knife"), name_tokens("knife block")) == 0.0
    assert head_match(name_tokens("fish slice"), name_tokens("slice")) == 0.0


def test_instrument_phrases_split_at_of_and_stop_at_the_next_clause():
    (one,) = instrument_phrases("lever the lid up with the end of the handle")
    assert one.segments == (("end",), ("handle",))
    (two,) = instrument_phrases("crack the walnuts with its bottom on the table")
    assert two.segments == (("bottom",),)
    assert instrument_phrases("stir the soup") == []


FUNCTIONS = [FunctionWords("drive", ("screw", "tighten"), ("screw",), ("drive",)),
             FunctionWords("turn", ("tighten", "turn"), ("bolt", "nut"), ("turn",)),
             FunctionWords("flip", ("flip", "turn over"), ("pancake",), ("flip",)),
             FunctionWords("drink", ("drink", "sip"), ("tea",), ("drink",))]


@pytest.mark.parametrize(("text", "afforded", "want"), [
    ("tighten the bolt", frozenset(), "turn"),            # a shared verb: what it is done to decides
    ("tighten the screw", frozenset(), "drive"),
    ("tighten it", frozenset({"turn"}), "turn"),           # else what the object affords
    ("turn the pancake over", frozenset(), "flip"),        # the longer phrase
    ("have a cup of tea", frozenset(), "drink"),           # no verb: the thing acted on
    ("fly a kite", frozenset(), None),
])
def test_read_function(text, afforded, want):
    got = read_function(FUNCTIONS, text, afforded)
    assert (got.function if got else None) == want


def test_a_reading_from_the_thing_acted_on_is_less_sure_than_one_from_the_verb():
    assert read_function(FUNCTIONS, "have a cup of tea").score < read_function(FUNCTIONS, "sip the tea").score


def test_words_naming_the_working_part_or_the_object_are_not_read_as_the_task():
    assert read_function(FUNCTIONS, "open it with the screw") is None
    assert read_function(FUNCTIONS, "screw the lid", ignore=frozenset(tokens("screw"))) is None

"""The phrasing adapter: a corpus of structured questions over made-up domains, paired with
natural wordings (`corpus`, `wordings`), and its LoRA fine-tune (`adapter`)."""

"""Training the parser: templated answers to fit on (`synth`) and the calibration fit (`fit`).

Nothing here imports `evals`: the eval sets are held out by reading their files
(`synth.HELD_OUT_DIR`, and the dev set's `synth.DEV_SET_DIR`), and cases are read with
`dialogue.parsing.cases`.
"""

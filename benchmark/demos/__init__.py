"""Demonstrations at controlled quality: ``quality`` (degradations of the scripted expert
and the quality ladder of ``ablations/demo_levels.toml``), ``datasets`` (generation, file
format, cache), ``report`` (the ladder's quality report), ``playback`` (the expert's success
rate) and ``images`` (the README's episode strips)."""

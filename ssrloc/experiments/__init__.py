"""Experiments: the library functions behind the commands. They combine the stages (scene -> map ->
container -> localization) and return dataclass summaries; they never print."""

"""The physics, apart from scenes, files and screens: the one pair law (``pair``), the sums every
loop layout builds on it (``sums``), the time-step advisor (``timestep``) and what a cutoff
leaves out (``truncation``)."""

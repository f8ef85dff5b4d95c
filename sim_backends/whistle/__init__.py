"""The simulated ELMO Whistle drive: ``config.WhistleConfig``, ``interpreter.WhistleDrive`` (protocol),
``servo.Servo`` (loops and profiler), ``recorder.Recorder``, ``scaling`` (gain units). See
``docs/simulated_whistle.md``."""

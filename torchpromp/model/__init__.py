"""The model layer: :class:`InteractionProMP`, its :class:`Posterior` and the streaming
:class:`OnlineConditioner`, on top of :mod:`torchpromp.core`."""

"""The contact's sub-models, one module per family: the normal elastic law (:mod:`.normal`) and the normal
damping (:mod:`.damping`). Each law is a pair of ``ti.func`` (force, and energy where it stores one) on the
overlap, with its parameter and its name, registered in its module's table; :mod:`taigran.physics.law`
composes the chosen ones at compile time. A new law is written in its family's module and registered there.
"""

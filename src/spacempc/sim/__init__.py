"""The closed loop around a controller: ON-OFF actuators and modulators (:mod:`.actuators`),
the RK4 plant (:mod:`.plant`) with injected faults (:mod:`.faults`), the simulation loop
(:mod:`.simulate`) and the time-major record it returns (:mod:`.result`).

Numerics only: nothing here draws or imports matplotlib; :meth:`Result.save` is the one place
that writes files (atomically)."""

"""The paper's two studies, built from iictrl blocks.

* :mod:`iictrl.studies.mds`: the mass-damper-spring study (§4.1, Figs. 2
  and 3);
* :mod:`iictrl.studies.ahv`: the hypersonic-vehicle flight controller
  (§4.2, Figs. 5 and 6), with its controller blocks in
  :mod:`iictrl.studies.ahv_control`;
* campaigns over the paper's uncertainty box
  (:mod:`iictrl.studies.campaign`, stored by
  :mod:`iictrl.studies.store`), the compared adaptive laws
  (:mod:`iictrl.studies.laws`, :mod:`iictrl.studies.compare`), fault
  scenarios (:mod:`iictrl.studies.faults`) and the reproduction of the
  paper's figures (:mod:`iictrl.studies.reproduce`, ``iictrl reproduce``).
"""

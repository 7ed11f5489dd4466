"""FMI 2.0 export: ssmr_plant.fmu (model exchange + co-simulation) and ssmr_controller.fmu
(co-simulation, the firmware step), built from the generated C by the system compiler."""

MODULE EGM_DMP_RWS
    ! EGM_DMP.mod for a controller run from the PC over Robot Web Services
    ! (egm-dmp rws, the supervisor of egm-dmp run --rws). The same file loads into
    ! both motion tasks: the task's name picks the arm and its UDP device.
    !
    ! The supervisor checks AUTO, switches the motors on, moves the program
    ! pointer to main and starts T_ROB_L and T_ROB_R together; main then runs
    ! EGMRunJoint, so starting RAPID starts the EGM session. It never activates or
    ! deactivates a task: both must be active in the FlexPendant's task panel.
    ! A motion supervision stop, a collision or a joint out of range stops RAPID;
    ! the supervisor reads the cause in the event log and starts main again.
    !
    ! Controller configuration as in EGM_DMP.mod (UDP Unicast Devices "EGM_L" to
    ! port 6511 and "EGM_R" to port 6512, External Motion Interface Data "default").

    CONST egm_minmax window := [-0.5, 0.5];
    CONST jointtarget home_r := [[0, -130, 30, 0, 40, 0], [-135, 9E9, 9E9, 9E9, 9E9, 9E9]];
    ! The left arm's start: the right one's with axis 7 mirrored. Not checked on a
    ! robot: jog the left arm there slowly once and correct it for your cell.
    CONST jointtarget home_l := [[0, -130, 30, 0, 40, 0], [135, 9E9, 9E9, 9E9, 9E9, 9E9]];
    VAR egmident egm_id;

    PROC main()
        EGMReset egm_id;
        EGMGetId egm_id;
        IF GetTaskName() = "T_ROB_L" THEN
            MoveAbsJ home_l, v100, fine, tool0;
            EGMSetupUC ROB_L, egm_id, "default", "EGM_L" \Joint \CommTimeout:=1;
        ELSE
            MoveAbsJ home_r, v100, fine, tool0;
            EGMSetupUC ROB_R, egm_id, "default", "EGM_R" \Joint \CommTimeout:=1;
        ENDIF
        EGMActJoint egm_id
            \Tool:=tool0
            \J1:=window \J2:=window \J3:=window \J4:=window \J5:=window \J6:=window \J7:=window
            \LpFilter:=20
            \SampleRate:=4
            \MaxPosDeviation:=1000
            \MaxSpeedDeviation:=90;
        EGMRunJoint egm_id, EGM_STOP_HOLD
            \J1 \J2 \J3 \J4 \J5 \J6 \J7
            \CondTime:=1E9
            \RampInTime:=0.05
            \PosCorrGain:=1;
        EGMReset egm_id;
        ! Stop here rather than loop: the supervisor decides whether to restart.
        Stop;
    ERROR
        IF ERRNO = ERR_UDPUC_COMM THEN
            ! The daemon went silent: event 41822 is in the log for the supervisor.
            TPWrite "EGM: no data from egm-dmp";
            EGMReset egm_id;
            Stop;
        ENDIF
    ENDPROC
ENDMODULE

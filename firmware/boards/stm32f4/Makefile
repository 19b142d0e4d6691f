# The STM32F4 port of the ppybench DAQ firmware (docs/firmware.md, "The STM32F4 board").
#
#   make TARGET=nucleo-f446re            the Nucleo-F446RE (ST-LINK's 8 MHz clock, USART2 VCP)
#   make TARGET=stm32f405                an STM32F405 board (HSE_HZ=... for its crystal)
#   make TARGET=stm32f405 LOOPBACK=1 QEMU=1   the image `.ci/board` boots in QEMU's netduinoplus2
#   make test                            the host unit tests of ring.c, latch.c, fxplant.c, stage.c,
#                                        span.c, dac.c, power.c, frontend.c, calrec.c, sense.c
#   make bench                           the control loop's cost images for QEMU (bench_control.c):
#                                        double in software, and float on the FPU (the estimator
#                                        in double)
#
# Options (make variables): LOOPBACK=1 puts the fixed-point actuator model in place of the
# ADC and DAC; QEMU=1 skips the clock tree QEMU does not model; HSE_HZ, HSE_BYPASS, BAUD and
# the calibration Y_ZERO_SUM, Y_PM_PER_COUNT, DAC_ZERO_CODE, DAC_SPAN_UV, V_MIN_UV, V_MAX_UV,
# SERIAL, STAGE_OFF_MS, SHUNT_OPEN_US, SENSOR_INPUT and the output sense's SENSE_V_SPAN_UV,
# SENSE_V_ZERO_CODE, SENSE_I_SPAN_UA, SENSE_I_ZERO_CODE (board.h). Output: target/firmware/stm32f4/<variant>/ppydaq.{elf,bin,hex}.

TARGET ?= nucleo-f446re
CROSS ?= arm-none-eabi-
CC := $(CROSS)gcc
OBJCOPY := $(CROSS)objcopy
SIZE := $(CROSS)size
HOSTCC ?= gcc

ROOT := ../../..
CORE := ../..

ifeq ($(TARGET),nucleo-f446re)
  LDSCRIPT := stm32f446re.ld
  DEFS := -DBOARD_NUCLEO_F446RE -DBOARD_NAME='"Nucleo-F446RE"' -DHSE_BYPASS=1
else ifeq ($(TARGET),stm32f405)
  LDSCRIPT := stm32f405.ld
  DEFS := -DBOARD_STM32F405 -DBOARD_NAME='"STM32F405"'
else
  $(error TARGET must be nucleo-f446re or stm32f405, not '$(TARGET)')
endif

VARIANT := $(TARGET)
ifeq ($(LOOPBACK),1)
  VARIANT := $(VARIANT)-loopback
  DEFS += -DBOARD_LOOPBACK -DY_PM_PER_COUNT=10000u
  SERIAL ?= PPY-F4-LOOPBACK
endif
ifeq ($(QEMU),1)
  VARIANT := $(VARIANT)-qemu
  DEFS += -DBOARD_QEMU
endif
# Calibration and link options given on the command line reach board.h.
DEFS += $(foreach v,HSE_HZ BAUD Y_ZERO_SUM Y_PM_PER_COUNT DAC_ZERO_CODE DAC_SPAN_UV V_MIN_UV V_MAX_UV TIM_CLK_HZ STAGE_OFF_MS SHUNT_OPEN_US SENSOR_INPUT SENSE_V_SPAN_UV SENSE_V_ZERO_CODE SENSE_I_SPAN_UA SENSE_I_ZERO_CODE,\
          $(if $($(v)),-D$(v)=$($(v))))
ifneq ($(SERIAL),)
  DEFS += -DSERIAL='"$(SERIAL)"'
endif

BUILD := $(ROOT)/target/firmware/stm32f4/$(VARIANT)
WARN := -std=c99 -pedantic -Wall -Wextra -Werror -Wconversion -Wshadow
# The FPU for the on-board loop's float build (docs/firmware.md, "Precision on the Cortex-M4F");
# -ffp-contract=off: no fused multiply-add, so it rounds each operation as the host tests do.
ARCH := -mcpu=cortex-m4 -mthumb -mfloat-abi=hard -mfpu=fpv4-sp-d16
# -fcallgraph-info=su: each function's frame and calls, for the stack figure (stack.awk).
CFLAGS := $(WARN) $(ARCH) -O2 -g -ffunction-sections -fdata-sections -ffreestanding \
          -fno-common -fcallgraph-info=su -ffp-contract=off -DPPY_CONTROL_FLOAT -I. -I$(CORE) $(DEFS)
LDFLAGS := $(ARCH) -nostartfiles --specs=nano.specs -Wl,--gc-sections -Wl,-Map=$(BUILD)/ppydaq.map \
           -L. -T$(LDSCRIPT)
SRCS := startup.c board.c main.c ring.c latch.c fxplant.c stage.c span.c dac.c power.c frontend.c calrec.c sense.c \
        $(CORE)/ppy_protocol.c $(CORE)/ppy_control.c $(CORE)/ppy_loop.c
HDRS := board.h regs.h ring.h latch.h fxplant.h stage.h span.h dac.h power.h frontend.h calrec.h sense.h \
        $(CORE)/ppy_protocol.h $(CORE)/ppy_control.h $(CORE)/ppy_loop.h

# Entry points for the stack figure; each word of STACK_LEVELS is one interrupt priority
# (board_init's order), alternatives separated by |; Default_Handler is every fault's.
STACK_ROOTS := main SysTick_Handler TIM2_IRQHandler DMA2_Stream0_IRQHandler ADC_IRQHandler USART2_IRQHandler \
               USART1_IRQHandler Default_Handler
STACK_LEVELS := SysTick_Handler TIM2_IRQHandler|DMA2_Stream0_IRQHandler|ADC_IRQHandler USART2_IRQHandler \
                USART1_IRQHandler Default_Handler

all: $(BUILD)/ppydaq.bin $(BUILD)/ppydaq.hex
	$(SIZE) $(BUILD)/ppydaq.elf
	@echo "stack, worst path of static frames (at least 4 KiB are kept free for it, sections.ld;"
	@echo "104-byte exception frames: the FPU's context stacked):"
	@awk -v roots="$(STACK_ROOTS)" -v levels="$(STACK_LEVELS)" -v frame=104 -f stack.awk $(BUILD)/*.ci

# Rebuilt whenever the options may have changed: the variant directory holds one set.
$(BUILD)/ppydaq.elf: $(SRCS) $(HDRS) $(LDSCRIPT) sections.ld stack.awk Makefile FORCE
	mkdir -p $(BUILD)
	rm -f $(BUILD)/*.ci
	$(CC) $(CFLAGS) $(LDFLAGS) -o $@ $(SRCS) -lm

$(BUILD)/ppydaq.bin: $(BUILD)/ppydaq.elf
	$(OBJCOPY) -O binary $< $@

$(BUILD)/ppydaq.hex: $(BUILD)/ppydaq.elf
	$(OBJCOPY) -O ihex $< $@

# st-flash (Debian's stlink-tools) writes the image at the start of flash.
flash: $(BUILD)/ppydaq.bin
	st-flash --reset write $< 0x08000000

HOST_BUILD := $(ROOT)/target/firmware/stm32f4/host
test:
	mkdir -p $(HOST_BUILD)
	$(HOSTCC) $(WARN) -O2 -I. -I$(CORE) -DBOARD_NUCLEO_F446RE -o $(HOST_BUILD)/test_board test/test_board.c ring.c latch.c fxplant.c stage.c span.c \
	    dac.c power.c frontend.c calrec.c sense.c $(CORE)/ppy_protocol.c -lm
	$(HOST_BUILD)/test_board

# The control loop (firmware/ppy_control.c) in the closed loop with the fixed-point plant,
# each step's instructions counted under QEMU's -icount (.ci/board-control runs them).
BENCH_SRCS := startup.c bench_control.c fxplant.c $(CORE)/ppy_control.c
BENCH_CFLAGS := $(WARN) -O2 -g -ffunction-sections -fdata-sections -fno-common -I. -I$(CORE) \
                -DBOARD_STM32F405
BENCH_LDFLAGS := -nostartfiles --specs=nano.specs -Wl,--gc-sections -L. -Tstm32f405.ld -lm
BENCH_DOUBLE := $(ROOT)/target/firmware/stm32f4/bench-double/bench.elf
BENCH_FLOAT := $(ROOT)/target/firmware/stm32f4/bench-float/bench.elf
bench: $(BENCH_DOUBLE) $(BENCH_FLOAT)
	$(SIZE) $^

$(BENCH_DOUBLE): $(BENCH_SRCS) fxplant.h $(CORE)/ppy_control.h stm32f405.ld sections.ld Makefile
	mkdir -p $(dir $@)
	$(CC) $(BENCH_CFLAGS) -mcpu=cortex-m4 -mthumb -mfloat-abi=soft -o $@ $(BENCH_SRCS) $(BENCH_LDFLAGS)

# -ffp-contract=off: no fused multiply-add, so the FPU rounds each operation as the host does.
$(BENCH_FLOAT): $(BENCH_SRCS) fxplant.h $(CORE)/ppy_control.h stm32f405.ld sections.ld Makefile
	mkdir -p $(dir $@)
	$(CC) $(BENCH_CFLAGS) -mcpu=cortex-m4 -mthumb -mfloat-abi=hard -mfpu=fpv4-sp-d16 \
	    -ffp-contract=off -DPPY_CONTROL_FLOAT -o $@ $(BENCH_SRCS) $(BENCH_LDFLAGS)

FORCE:
.PHONY: all flash test bench FORCE
